"""Program text a user gives (a preamble block, the camera's capture code, a job name):
checked against a whitelist grammar before it goes into a program.

A user's text is never pasted: each entry must be **one block** of NC words, each word
a letter and a plain number (``G43.4``, ``H1``, ``P0.05``), separated by spaces, with at
most one plain comment in parentheses. What is refused, and why:

- a line break or other control character, ``%`` (the tape mark that ends a program on
  many controls) and ``;`` (a second block, or a comment that hides the rest): each
  would smuggle further blocks into the program;
- a comma inside a comment, nested or unbalanced parentheses: LinuxCNC's active comments
  (``(LOGOPEN,file)``, ``(PROBEOPEN,file)``, ``(LOG,…)``, ``(DEBUG,…)``, ``(PRINT,…)``,
  ``(ABORT,…)``) all take a comma, and an unbalanced parenthesis comments out the
  blocks we write after it;
- ``#`` parameters, ``[`` expressions, ``O`` words (subroutines, loops), ``N`` numbers;
- **motion**: the axis words X Y Z A B C U V W, arc words I J K R, and the G-codes that
  move or shift the machine (G0 … G3, G5.x but Fanuc's G05.1 Q…, G28, G30, G33, G38.x,
  G53, canned cycles G73 … G89), or change the coordinates the program runs in (G10 writes
  offsets and tables, G92 shifts them, G52 too): a preamble or a capture code that moved the head
  would rapid it into the part, and one that shifted the coordinates would put every
  following move off the part by the shift;
- modal codes that change how the program's numbers are read: inch units (G20),
  incremental distances (G91), cutter compensation (G41, G42), scaling, mirroring and
  rotation (G50, G51, G68), the feed mode (G93 … G96: the program sets its own), lathe
  diameter modes (G7, G8): after any of them the corrected moves land elsewhere;
- program flow and tool change: M0/M1 and M60 (stop; the capture runs unattended), M2 and
  M30 (end: the rest of the program would be lost), M6 (tool change: the changer moves
  the head), M98/M99 (subprogram calls: any text).

The capture code is stricter still: it triggers a camera, so its words are only G4 (a
dwell, with P or, on Siemens, F) and M words of I/O (M62 … M68) or of the machine
builder (M100 and above), with their P, Q and L values.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

from ..errors import InputError

__all__ = [
    "MAX_BLOCK_CHARS",
    "MAX_NAME_CHARS",
    "check_block",
    "check_blocks",
    "check_capture_code",
    "check_name",
]

#: Longest block a user may give, characters.
MAX_BLOCK_CHARS = 256
#: Longest job name (written into a comment of the program's header), characters.
MAX_NAME_CHARS = 200

_WORD = re.compile(r"([A-Z])([+-]?(?:\d+\.?\d*|\.\d+))")
_AXES = set("XYZABCUVWIJKR")
_FORBIDDEN_LETTERS = set("ON")
#: G-codes that move the machine or change the coordinates the program runs in.
_MOTION_G = (
    {0, 1, 2, 3, 28, 30, 33, 53, 10, 52, 92} | set(range(73, 90)) | {5}  # G5, G5.1, G5.2
)
#: G-codes that change how the following blocks' numbers are read: inch (G20),
#: incremental (G91), cutter compensation (G41, G42), scaling and mirroring (G50, G51),
#: rotation (G68), feed modes (G93 … G96), lathe diameter modes (G7, G8).
_MODAL_G = {7, 8, 20, 41, 42, 50, 51, 68, 91, 93, 94, 95, 96}
_STOP_M = {0, 1, 2, 6, 30, 60, 98, 99}
_CAPTURE_LETTERS = set("GMPQLF")
_FORBIDDEN_CHARS = {
    "%": "a tape mark",
    ";": "a block separator or comment",
    "#": "a parameter",
    "[": "an expression",
    "]": "an expression",
}


def _fail(where: str, text: str, why: str) -> InputError:
    return InputError(f"{where}: {why} in {text[:40]!r}")


def _split(text: str, where: str) -> tuple[str, str]:
    """(words, comment) of one block after the character checks."""
    bad = [ch for ch in text if ord(ch) < 32 or ord(ch) >= 127]
    if bad:
        raise _fail(where, text, f"one block per entry, of ASCII words: no {bad[0]!r}")
    if len(text) > MAX_BLOCK_CHARS:
        raise _fail(where, text, f"longer than {MAX_BLOCK_CHARS} characters")
    for ch, why in _FORBIDDEN_CHARS.items():
        if ch in text:
            raise _fail(where, text, f"no {ch!r} ({why})")
    opened = text.count("(")
    if opened != text.count(")") or opened > 1:
        raise _fail(where, text, "at most one comment, with balanced parentheses")
    comment = ""
    if opened:
        a, b = text.index("("), text.index(")")
        if b < a or b != len(text.rstrip()) - 1:
            raise _fail(where, text, "a comment only at the block's end, with balanced parentheses")
        comment = text[a + 1 : b]
        if "," in comment:
            why = "no ',' in a comment (LinuxCNC's LOGOPEN, PROBEOPEN … take one)"
            raise _fail(where, text, why)
        text = text[:a]
    return text.upper(), comment


def _words(text: str, where: str, original: str) -> list[tuple[str, float]]:
    words = []
    for token in text.split():
        pos = 0
        while pos < len(token):
            m = _WORD.match(token, pos)
            if m is None:
                raise _fail(where, original, f"not an NC word: {token[pos : pos + 12]!r}")
            value = float(m.group(2))
            if not math.isfinite(value) or abs(value) > 1e6:
                raise _fail(where, original, f"the value of {m.group(0)!r} is out of range")
            words.append((m.group(1), value))
            pos = m.end()
    return words


def check_block(text: str, where: str = "block") -> str:
    """``text`` stripped if it is one safe set-up block (module docstring), else an
    :class:`InputError` naming ``where`` and the reason."""
    original = str(text)
    body, _ = _split(original, where)
    words = _words(body, where, original)
    letters = {w for w, _ in words}
    for letter, value in words:
        if letter in _AXES:
            raise _fail(where, original, f"no axis or arc word ({letter}: it moves the machine)")
        if letter in _FORBIDDEN_LETTERS:
            raise _fail(where, original, f"no {letter} word (program flow)")
        if letter == "G" and value == 5.1 and "Q" in letters:
            continue  # Fanuc's G05.1 Q1 (AI contour control), a mode; LinuxCNC's G5.1
            # spline needs the X Y I J words refused above, so it cannot move here
        if letter == "G" and int(value) in _MOTION_G:
            raise _fail(
                where, original, f"no G{value:g}: it moves the machine or shifts its coordinates"
            )
        if letter == "G" and int(value) in _MODAL_G:
            raise _fail(
                where, original, f"no G{value:g}: it changes how the program's numbers are read"
            )
        if letter == "G" and 38 <= value < 39:
            raise _fail(where, original, f"no G{value:g}: a probing move")
        if letter == "M" and value in _STOP_M:
            raise _fail(where, original, f"no M{value:g}: it stops, ends or changes the program")
    return original.strip()


def check_capture_code(code: str, where: str = "capture code") -> str:
    """The capture code (blocks separated by ``;``) if each block is a camera trigger:
    G4 dwells and I/O or machine-builder M words (module docstring); else InputError."""
    text = str(code).strip()
    blocks = [b.strip() for b in text.split(";")]
    if not any(blocks):
        raise InputError(f"{where}: empty")
    if len(blocks) > 16:
        raise InputError(f"{where}: at most 16 blocks, got {len(blocks)}")
    for k, block in enumerate(blocks):
        label = f"{where} block {k + 1}"
        if not block:
            raise _fail(label, text, "an empty block")
        body, comment = _split(block, label)
        if comment:
            raise _fail(label, block, "no comment")
        words = _words(body, label, block)
        letters = {w for w, _ in words}
        if not letters <= _CAPTURE_LETTERS:
            bad = sorted(letters - _CAPTURE_LETTERS)[0]
            raise _fail(label, block, f"no {bad} word: a capture code only dwells and switches")
        for letter, value in words:
            if letter == "G" and value != 4:
                raise _fail(label, block, f"no G{value:g}: only G4 (dwell)")
            io_or_builder = value == int(value) and (62 <= value <= 68 or value >= 100)
            if letter == "M" and not io_or_builder:
                raise _fail(label, block, f"no M{value:g}: only I/O (M62 … M68) or M100 and above")
        if "F" in letters and "G" not in letters:
            raise _fail(label, block, "an F word only as a G4 dwell's time")
        if "G" in letters:
            dwell = [v for w, v in words if w in "PF"]
            if any(v < 0 or v > 3.6e6 for v in dwell):
                raise _fail(label, block, "a dwell of 0 … 3.6e6 (an hour in ms, Fanuc's unit)")
    return ";".join(blocks)


def check_name(text: str, where: str = "job name") -> str:
    """A job name for a program's header: printable ASCII without ``%``, ``;``,
    parentheses or brackets, at most :data:`MAX_NAME_CHARS` characters."""
    name = str(text)
    bad = [ch for ch in name if ord(ch) < 32 or ord(ch) >= 127 or ch in "%;()[]#"]
    if bad:
        raise InputError(f"{where}: no {bad[0]!r} in a job name, got {name[:40]!r}")
    if len(name) > MAX_NAME_CHARS:
        raise InputError(f"{where}: at most {MAX_NAME_CHARS} characters, got {len(name)}")
    return name.strip()


def check_blocks(blocks: Sequence[str], where: str) -> tuple[str, ...]:
    """Each of ``blocks`` through :func:`check_block`; empty ones dropped."""
    out = []
    for k, block in enumerate(blocks):
        b = check_block(block, f"{where}[{k}]")
        if b:
            out.append(b)
    return tuple(out)
