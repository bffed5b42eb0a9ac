"""An image file's size from its header, checked before OpenCV decodes it.

OpenCV decodes up to 2³⁰ pixels (4 GiB as 16-bit RGBA) from a PNG or TIFF of a few
megabytes; the header says how many there are. A frame of more than
:data:`MAX_IMAGE_PIXELS` is refused before a byte of it is decoded.
"""

from __future__ import annotations

import os
import warnings

from .._limits import COUNTS
from ..errors import InputError

__all__ = ["MAX_IMAGE_PIXELS", "check_image_header"]

#: Most pixels of one frame: 2²⁵ (33.5 Mpx, 1.7 × the paper's 5472 × 3648 sensor).
#: Reading one takes 64 MiB and 2 B a pixel (8-bit grey) … 16 B a pixel (16-bit RGBA,
#: decoded and turned grey): at most 0.6 GB (measured under RLIMIT_AS).
MAX_IMAGE_PIXELS = COUNTS["image_pixels"].high


def check_image_header(path: str | os.PathLike[str], name: str) -> tuple[int, int] | None:
    """(width, height) from the header of the image at ``path`` when it is one Pillow
    identifies (PNG, TIFF, …), after refusing more than :data:`MAX_IMAGE_PIXELS`; None
    when it identifies none (OpenCV then says whether it can read it)."""
    try:
        from PIL import Image
    except ImportError:  # pragma: no cover - matplotlib brings Pillow
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # Pillow's own bomb warning: we decide here
            with Image.open(path) as im:  # reads the header only
                width, height = (int(v) for v in im.size)
    except Image.DecompressionBombError:
        raise InputError(
            f"shot {name}: the image has more than the {MAX_IMAGE_PIXELS} pixels we read"
        ) from None
    except Exception:  # not an image Pillow knows (or a corrupt header): OpenCV decides
        return None
    if width * height > MAX_IMAGE_PIXELS:
        raise InputError(
            f"shot {name}: a {width} × {height} image has more than the {MAX_IMAGE_PIXELS} "
            "pixels we read"
        )
    return width, height
