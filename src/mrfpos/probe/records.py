"""The records that pass between the steps, read back as they were written.

Each record is a frozen dataclass with ``to_dict`` (JSON-ready) and ``from_dict`` (every
check of the file, once, with the file and key in the message), and one reader:

==================== ====================================== ===============================
record               file                                   reader
==================== ====================================== ===============================
:class:`VisionPrior` vision result JSON (``mrfpos vision``)  :func:`read_vision`
:class:`ProbeReading` probe CSV ``x,y,z[,i,j,k]`` and its     :func:`read_probe`
                     sidecar ``<csv>.json``
:class:`LocatedPose` localization JSON (``mrfpos locate``)   :func:`read_located`
==================== ====================================== ===============================

(the stylus calibration's record and reader are :class:`mrfpos.machine.stylus.StylusCalibration`
and :func:`~mrfpos.machine.stylus.read_stylus`.)

The probe CSV keeps the contract's columns; what the points need besides (the tip radius
they were read with, the plan and the part) goes into a sidecar ``points.csv.json`` beside
it, holding the SHA-256 of the CSV's text, so that a CSV edited or replaced after it was
written is not read with another file's radius. The localization JSON carries the
workpiece's digest (:func:`~mrfpos.geometry.workpiece.workpiece_digest`): a located pose
of another part is refused by :meth:`LocatedPose.check_workpiece`; a file of an older
version without a digest is accepted with a warning.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._io import read_json_input, read_text_input, write_text_atomic
from .._limits import check_limit
from .._schema import number, numbers
from ..errors import InputError
from ..geometry.workpiece import Workpiece, workpiece_digest
from .io import format_probe_csv, read_probe_csv

__all__ = [
    "PROBE_SIDECAR_FORMAT",
    "LocatedPose",
    "ProbeReading",
    "VisionPrior",
    "read_located",
    "read_probe",
    "read_vision",
    "sidecar_path",
]

Array = NDArray[np.float64]

#: The ``format`` of a probe CSV's sidecar.
PROBE_SIDECAR_FORMAT = "mrfpos-probe-reading-1"


def _text(data: Mapping[str, Any], key: str, where: str) -> str:
    v = data.get(key, "")
    if v is None:
        return ""
    if not isinstance(v, str) or len(v) > 2000:
        raise InputError(f"{where}: {key}: expected a string")
    return v


# -- the camera's result -----------------------------------------------------------------
@dataclass(frozen=True)
class VisionPrior:
    """The camera's result as the localization uses it (the contract's vision JSON).

    Attributes
    ----------
    x, y : float
        Centre of the part's outline, machine frame, mm.
    c : float
        C angle, deg.
    std : (float, float, float)
        σ of x, y (mm) and c (deg), all > 0.
    warnings : tuple of str
        The vision's failed self-checks (allowed through): they enter the verdict.
    markers_mm : (2, 2) ndarray or None
        Machine x, y of markers 1 and 2, mm, when the result lists them (their C is
        checked against ``c``).
    std_from : str
        ``"vision"`` (the pipeline's own σ) or ``"job"`` (a job's ``vision.sigma``).
    covered : tuple of str
        Failed self-checks whose effect the widened σ covers: notes of the verdict while
        the pose stays well inside the budget, not reasons.
    field_mm : (float, float) or None
        The camera's field on the part (width, height, mm): the default capture range in
        x, y is half of it.
    """

    x: float
    y: float
    c: float
    std: tuple[float, float, float]
    warnings: tuple[str, ...] = ()
    markers_mm: Array | None = field(default=None, repr=False)
    std_from: str = "vision"
    covered: tuple[str, ...] = ()
    field_mm: tuple[float, float] | None = None

    @property
    def value(self) -> Array:
        """[x, y, c] (mm, mm, deg)."""
        return np.array([self.x, self.y, self.c])

    @property
    def std_array(self) -> Array:
        """[σx, σy, σc] (mm, mm, deg)."""
        return np.array(self.std, dtype=float)

    def with_std(
        self, sigma_mm: float | None = None, sigma_c_deg: float | None = None
    ) -> VisionPrior:
        """The same result with σx = σy = ``sigma_mm`` and/or σc = ``sigma_c_deg``."""
        if sigma_mm is None and sigma_c_deg is None:
            return self
        sx, sy, sc = self.std
        if sigma_mm is not None:
            sx = sy = float(sigma_mm)
        if sigma_c_deg is not None:
            sc = float(sigma_c_deg)
        return replace(self, std=(sx, sy, sc), std_from="job")

    def to_dict(self) -> dict[str, Any]:
        """The contract's vision result plus ``warnings``, ``std_from`` and ``markers``."""
        out: dict[str, Any] = {
            "x": self.x,
            "y": self.y,
            "c": self.c,
            "std": list(self.std),
            "std_from": self.std_from,
            "warnings": list(self.warnings),
            "covered": list(self.covered),
        }
        if self.field_mm is not None:
            out["field_mm"] = list(self.field_mm)
        if self.markers_mm is not None:
            out["markers"] = [
                {"index": i + 1, "x": float(m[0]), "y": float(m[1])}
                for i, m in enumerate(self.markers_mm)
            ]
        return out

    @classmethod
    def from_dict(cls, data: Any, where: str = "vision") -> VisionPrior:
        """Check a vision result mapping (further keys allowed).

        Raises
        ------
        InputError
            Naming ``where`` and the key: a key missing, a value not a number or
            implausible, a σ not positive, warnings not strings, markers not two x, y.
        """
        if isinstance(data, VisionPrior):
            return data
        if not isinstance(data, Mapping):
            raise InputError(f"{where}: expected a mapping with keys x, y, c, std")
        for key in ("x", "y", "c", "std"):
            if key not in data:
                raise InputError(f"{where}: missing key {key!r}")
        x, y, c = (
            number(data[k], f"{where}: {k}", quantity=q)
            for k, q in (("x", "coordinate_mm"), ("y", "coordinate_mm"), ("c", "angle_deg"))
        )
        std = data["std"]
        if not isinstance(std, list | tuple | np.ndarray) or len(std) != 3:
            raise InputError(f"{where}: std: expected three numbers [sx_mm, sy_mm, sc_deg]")
        s = tuple(
            number(v, f"{where}: std[{i}]", quantity="sigma_deg" if i == 2 else "sigma_mm")
            for i, v in enumerate(std)
        )
        if min(s) <= 0:
            raise InputError(f"{where}: std: must be positive, got {list(s)}")
        w, cov = (_strings(data, key, where) for key in ("warnings", "covered"))
        f = data.get("field_mm")
        fov = None
        if f is not None:
            if not isinstance(f, list | tuple) or len(f) != 2:
                raise InputError(f"{where}: field_mm: expected [width, height] in mm")
            fov = tuple(
                number(v, f"{where}: field_mm[{i}]", quantity="length_mm") for i, v in enumerate(f)
            )
        markers = data.get("markers")
        m = None
        if markers:
            if not isinstance(markers, list | tuple) or len(markers) != 2:
                raise InputError(f"{where}: markers: expected two markers with x, y (mm)")
            m = np.array(
                [
                    [
                        number(
                            mk.get(k) if isinstance(mk, Mapping) else None,
                            f"{where}: markers[{i}]: {k}",
                            quantity="coordinate_mm",
                        )
                        for k in ("x", "y")
                    ]
                    for i, mk in enumerate(markers)
                ]
            )
        std_from = _text(data, "std_from", where) or "vision"
        return cls(x, y, c, s, w, m, std_from, cov, fov)  # type: ignore[arg-type]


def _strings(data: Mapping[str, Any], key: str, where: str) -> tuple[str, ...]:
    """An optional list of strings (``warnings``, ``covered``); absent or null: empty."""
    w = data.get(key) or []
    if not isinstance(w, list | tuple) or not all(isinstance(v, str) for v in w):
        raise InputError(f"{where}: {key}: expected a list of strings")
    return tuple(w)


def read_vision(path: str | os.PathLike[str]) -> VisionPrior:
    """Read a vision result JSON (``mrfpos vision --out``): the one reader of the file."""
    return VisionPrior.from_dict(read_json_input(path, "vision"), str(path))


# -- the probe's points ------------------------------------------------------------------
def sidecar_path(csv: str | os.PathLike[str]) -> Path:
    """The sidecar of a probe CSV: ``<csv>.json`` beside it (``points.csv.json``)."""
    p = Path(csv)
    return p.with_name(p.name + ".json")


def _digest_text(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


@dataclass(frozen=True)
class ProbeReading:
    """Probe points with what they were measured with.

    Attributes
    ----------
    points : (n, 3) ndarray
        Ball centres at trigger, machine frame, mm.
    approach : (n, 3) ndarray or None
        Unit approach directions (the CSV's i, j, k).
    tip_radius_mm : float or None
        The ball radius the points were read with (a stylus qualification's effective
        radius, else the plan's nominal one); None when the file does not say (a CSV
        without a sidecar).
    tip_radius_source : str
        Where the radius came from, in words.
    plan_id : str
        The measuring plan the points were read against ("" if none).
    control : str
    workpiece : str
        The part's name in the plan ("" if unknown or a reference sphere).
    workpiece_digest : str
        :func:`~mrfpos.geometry.workpiece.workpiece_digest` of the plan's part.
    """

    points: Array
    approach: Array | None = field(default=None, repr=False)
    tip_radius_mm: float | None = None
    tip_radius_source: str = ""
    plan_id: str = ""
    control: str = ""
    workpiece: str = ""
    workpiece_digest: str = ""

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])

    def metadata(self) -> dict[str, Any]:
        """The sidecar's content, without the CSV's hash: radius, plan and part."""
        return {
            "format": PROBE_SIDECAR_FORMAT,
            "n_points": self.n_points,
            "tip_radius_mm": self.tip_radius_mm,
            "tip_radius_source": self.tip_radius_source,
            "plan_id": self.plan_id,
            "control": self.control,
            "workpiece": self.workpiece,
            "workpiece_digest": self.workpiece_digest,
        }

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: the metadata, the points and the approach directions."""
        return self.metadata() | {
            "points": self.points.tolist(),
            "approach": None if self.approach is None else self.approach.tolist(),
        }

    @classmethod
    def from_dict(cls, data: Any, where: str = "probe reading") -> ProbeReading:
        """Check a reading mapping (:meth:`to_dict`; ``approach`` and the metadata optional)."""
        if not isinstance(data, Mapping):
            raise InputError(f"{where}: expected a mapping")
        if "points" not in data:
            raise InputError(f"{where}: missing key 'points'")
        pts = numbers(data["points"], f"{where}: points", (None, 3))
        for k in range(pts.shape[0]):
            for j in range(3):
                check_limit("coordinate_mm", pts[k, j], f"{where}: points[{k}]")
        approach = data.get("approach")
        A = None
        if approach is not None:
            A = numbers(approach, f"{where}: approach", pts.shape)
            norm = np.linalg.norm(A, axis=1)
            if np.any(norm < 1e-9):
                raise InputError(f"{where}: approach: a zero vector")
            A = A / norm[:, None]
        return cls(points=pts, approach=A, **_reading_metadata(data, where))

    def write(self, path: str | os.PathLike[str]) -> dict[str, Path]:
        """The contract's CSV ``x,y,z[,i,j,k]`` and its sidecar ``<csv>.json``, each atomic.

        Returns
        -------
        dict
            ``{"points": csv, "sidecar": json}``.
        """
        text = format_probe_csv(self.points, self.approach)
        csv = write_text_atomic(path, text)
        meta = self.metadata() | {"points_file": csv.name, "points_sha256": _digest_text(text)}
        side = write_text_atomic(
            sidecar_path(csv), json.dumps(meta, indent=2, allow_nan=False) + "\n"
        )
        return {"points": csv, "sidecar": side}

    def radius(self, workpiece: Workpiece | None = None) -> tuple[float, str]:
        """The tip radius to locate with and its source: the reading's, else the part's
        nominal one, else 0."""
        if self.tip_radius_mm is not None:
            return self.tip_radius_mm, self.tip_radius_source or f"{self.tip_radius_mm:g} mm"
        r = (workpiece.tip_radius_mm if workpiece is not None else None) or 0.0
        return r, (
            f"nominal {r:g} mm (no stylus calibration: the trigger's pre-travel is not compensated)"
        )

    def check_workpiece(self, workpiece: Workpiece, where: str = "probe") -> None:
        """Refuse points measured on another part (when the reading names its part)."""
        if self.workpiece_digest and self.workpiece_digest != workpiece_digest(workpiece):
            raise InputError(
                f"{where}: measured on {self.workpiece or 'another part'} "
                f"[{self.workpiece_digest}], not on {workpiece.name} "
                f"[{workpiece_digest(workpiece)}]"
            )


def _reading_metadata(data: Mapping[str, Any], where: str) -> dict[str, Any]:
    r = data.get("tip_radius_mm")
    tip = None
    if r is not None:
        tip = number(r, f"{where}: tip_radius_mm", quantity="tip_radius_mm")
        if tip < 0:
            raise InputError(f"{where}: tip_radius_mm: must not be negative, got {r!r}")
    return {
        "tip_radius_mm": tip,
        **{
            k: _text(data, k, where)
            for k in ("tip_radius_source", "plan_id", "control", "workpiece", "workpiece_digest")
        },
    }


def read_probe(path: str | os.PathLike[str]) -> ProbeReading:
    """Read a probe CSV and, when it has one, its sidecar: the one reader of the pair.

    Raises
    ------
    InputError
        The CSV's own problems (:func:`~mrfpos.probe.io.read_probe_csv`), a sidecar that
        is not one, or one written for another CSV (its hash or point count differs).
    """
    points, approach = read_probe_csv(path)
    side = sidecar_path(path)
    if not side.exists():
        return ProbeReading(points=points, approach=approach)
    text = read_text_input(path, "probe", encoding="utf-8-sig")
    data = read_json_input(side, "probe sidecar")
    where = str(side)
    if not isinstance(data, Mapping) or data.get("format") != PROBE_SIDECAR_FORMAT:
        raise InputError(f"{where}: not a probe sidecar (format {PROBE_SIDECAR_FORMAT!r})")
    if data.get("points_sha256") != _digest_text(text) or data.get("n_points") != len(points):
        raise InputError(
            f"{where}: written for another {Path(path).name} (the CSV was changed after "
            "it): delete the sidecar, or write the CSV again"
        )
    return ProbeReading(points=points, approach=approach, **_reading_metadata(data, where))


# -- the located pose --------------------------------------------------------------------
@dataclass(frozen=True)
class LocatedPose:
    """What a localization JSON carries for the steps after it (program, offsets).

    Attributes
    ----------
    pose : (6,) ndarray
        g = [x, y, z, a, b, c], mm and deg, workpiece to machine.
    std : (6,) ndarray or None
    covariance : (6, 6) ndarray or None
    workpiece : str
        The part located ("" in a file of an older version).
    workpiece_digest : str
        Its :func:`~mrfpos.geometry.workpiece.workpiece_digest` ("" in an older file).
    tip_radius_mm : float or None
        The ball radius it was located with.
    method : str
    within_tolerance : bool or None
    reason : str
        The verdict's first reason when it is not within tolerance ("" otherwise).
    source : str
        The file it was read from ("" in memory).
    """

    pose: Array
    std: Array | None = field(default=None, repr=False)
    covariance: Array | None = field(default=None, repr=False)
    workpiece: str = ""
    workpiece_digest: str = ""
    tip_radius_mm: float | None = None
    method: str = ""
    within_tolerance: bool | None = None
    reason: str = ""
    source: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "pose": self.pose.tolist(),
            "std": None if self.std is None else self.std.tolist(),
            "covariance": None if self.covariance is None else self.covariance.tolist(),
            "workpiece": self.workpiece,
            "workpiece_digest": self.workpiece_digest,
            "tip_radius_mm": self.tip_radius_mm,
            "method": self.method,
            "within_tolerance": self.within_tolerance,
        }

    @classmethod
    def from_dict(cls, data: Any, where: str = "localization") -> LocatedPose:
        """Check a localization mapping: only ``pose`` is required.

        Raises
        ------
        InputError
            Naming ``where`` and the key: no ``pose``, wrong sizes, implausible values.
        """
        if not isinstance(data, Mapping) or "pose" not in data:
            raise InputError(f"{where}: missing key 'pose'")
        if data["pose"] is None:
            raise InputError(f"{where}: pose: expected six numbers x, y, z, a, b, c")
        pose = numbers(data["pose"], f"{where}: pose", (6,))
        for k in range(6):
            check_limit("coordinate_mm" if k < 3 else "angle_deg", pose[k], f"{where}: pose[{k}]")
        std = cov = None
        if data.get("std") is not None:
            std = numbers(data["std"], f"{where}: std", (6,))
        if data.get("covariance") is not None:
            cov = numbers(data["covariance"], f"{where}: covariance", (6, 6))
        r = data.get("tip_radius_mm")
        tip = None if r is None else number(r, f"{where}: tip_radius_mm")
        within = data.get("within_tolerance")
        if within is not None and not isinstance(within, bool):
            raise InputError(f"{where}: within_tolerance: expected true or false")
        verdict = data.get("verdict")
        reasons = verdict.get("reasons") if isinstance(verdict, Mapping) else None
        reason = str(reasons[0])[:200] if isinstance(reasons, list) and reasons else ""
        return cls(
            pose=pose,
            std=std,
            covariance=cov,
            workpiece=_text(data, "workpiece", where),
            workpiece_digest=_text(data, "workpiece_digest", where),
            tip_radius_mm=tip,
            method=_text(data, "method", where),
            within_tolerance=within,
            reason=reason,
            source=where,
        )

    def check_workpiece(self, workpiece: Workpiece, where: str | None = None) -> list[str]:
        """Refuse a pose located on another part; a pose without a digest (an older file)
        passes with a warning.

        Returns
        -------
        list of str
            The warnings (empty when the digest matches).

        Raises
        ------
        InputError
            One line: the file, the part it located and the part given.
        """
        w = where or self.source or "located"
        digest = workpiece_digest(workpiece)
        if not self.workpiece_digest:
            if self.workpiece and self.workpiece != workpiece.name:
                raise InputError(f"{w}: the pose of {self.workpiece}, not of {workpiece.name}")
            return [
                f"{w}: no workpiece digest (written by an older mrfpos): not checked that it "
                f"located {workpiece.name}"
            ]
        if self.workpiece_digest != digest:
            raise InputError(
                f"{w}: the pose of {self.workpiece or 'another part'} [{self.workpiece_digest}], "
                f"not of {workpiece.name} [{digest}]"
            )
        return []


def read_located(path: str | os.PathLike[str]) -> LocatedPose:
    """Read a localization JSON (``mrfpos locate --out``): the one reader of the file."""
    return LocatedPose.from_dict(read_json_input(path, "localization"), str(path))
