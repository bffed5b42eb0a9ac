"""Grey-level histogram and the paper's automatic threshold (eqs. 21–22, Fig. 13).

The histogram S of the closed image is bimodal (part and background). AMPD (automatic
multiscale-based peak detection, Scholkmann, Boss & Wolf, Algorithms 5:588, 2012) finds
its two peaks s_a < s_b (eq. 21); AMPD on the negated histogram between them finds the
valley s_c (eq. 22), the threshold. Otsu's and the triangle method are here as well, for
the comparison of Fig. 12 and as the fallback when the two peaks cannot be found.
"""

from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "Histogram",
    "ThresholdResult",
    "ThresholdWarning",
    "ampd",
    "ampd_threshold",
    "grey_histogram",
    "histogram_valleys",
    "otsu_index",
    "peaks_and_valley",
    "triangle_index",
]

#: AMPD's scalogram has (N/2) × N entries; histograms are rebinned to at most this many.
MAX_BINS = 1024


class ThresholdWarning(UserWarning):
    """The histogram did not show two peaks; the threshold fell back to Otsu's."""


@dataclass(frozen=True, eq=False)
class Histogram:
    """Grey-level histogram of an image.

    Attributes
    ----------
    counts : (n,) ndarray
        Pixels per bin.
    lo : float
        Grey level of the centre of bin 0.
    width : float
        Grey levels per bin (1 for an 8-bit image with 256 bins).
    """

    counts: NDArray[np.float64]
    lo: float
    width: float

    def level(self, index: float) -> float:
        """Grey level of (fractional) bin ``index``."""
        return self.lo + self.width * float(index)

    @property
    def levels(self) -> NDArray[np.float64]:
        """Grey level of each bin centre."""
        return self.lo + self.width * np.arange(len(self.counts))


@dataclass(frozen=True, eq=False)
class ThresholdResult:
    """A threshold and how it was found.

    Attributes
    ----------
    threshold : float
        Grey level; a pixel above it is "bright".
    method : str
        ``"ampd"`` (the paper's), or ``"otsu"`` (fallback).
    peaks : (float, float) or None
        Grey levels of the two histogram peaks s_a < s_b (AMPD only).
    valley : float or None
        Grey level of the valley s_c (AMPD only).
    histogram : Histogram
    note : str
        Why the fallback was taken, when it was.
    """

    threshold: float
    method: str
    peaks: tuple[float, float] | None
    valley: float | None
    histogram: Histogram
    note: str = ""


# -- AMPD ------------------------------------------------------------------------------
def ampd(x: ArrayLike, *, detrend: bool = True, max_scale: int | None = None) -> NDArray[np.intp]:
    """Indices of the peaks of a 1-D signal by AMPD (Scholkmann et al. 2012).

    Parameters
    ----------
    x : (N,) array_like
        The signal (a histogram here), N ≤ a few thousand: the local-maxima scalogram
        has ⌈N/2⌉ − 1 rows of N entries.
    detrend : bool
        Remove the least-squares straight line first, as the original does.
    max_scale : int, optional
        Largest scale k of the scalogram (default ⌈N/2⌉ − 1, the original's). A limit
        (the ``LSMlimit`` of common implementations) lets AMPD resolve peaks closer
        together than the dominant scale.

    Returns
    -------
    (k,) ndarray of int
        Peak indices, increasing.

    Notes
    -----
    Row k of the scalogram marks, for each i, whether x_i is larger than both x_{i−k}
    and x_{i+k}. γ_k counts the non-maxima of row k; the rows up to λ = argmin γ_k are
    kept, and a peak is an i that is a local maximum at every scale 1 … λ. The original
    gives non-maxima the value 1 + r with r random so that the column standard deviation
    is zero only for peaks; asking for "maximum in all rows" directly is the same test
    without random numbers.
    """
    x = np.asarray(x, dtype=float).ravel()
    n = x.size
    if n < 3:
        return np.zeros(0, dtype=np.intp)
    if detrend:
        t = np.arange(n, dtype=float)
        x = x - np.polyval(np.polyfit(t, x, 1), t)
    L = int(np.ceil(n / 2.0)) - 1
    if max_scale is not None:
        L = min(L, int(max_scale))
    if L < 1:
        return np.zeros(0, dtype=np.intp)
    is_max = np.zeros((L, n), dtype=bool)
    for k in range(1, L + 1):
        is_max[k - 1, k : n - k] = (x[k : n - k] > x[: n - 2 * k]) & (x[k : n - k] > x[2 * k :])
    gamma = (~is_max).sum(axis=1)
    lam = int(np.argmin(gamma)) + 1
    peaks = np.nonzero(is_max[:lam].all(axis=0))[0]
    return peaks.astype(np.intp)


# -- histograms ------------------------------------------------------------------------
def grey_histogram(image: ArrayLike, *, bins: int = 256) -> Histogram:
    """Grey-level histogram; 16-bit images are rebinned for AMPD.

    Parameters
    ----------
    image : 2-D array_like of uint8, uint16 or float
    bins : int
        Largest number of bins. An 8-bit image gets one bin per grey level (the paper's
        S = [s_1 … s_255]). A 16-bit image is counted per code and rebinned into bins of
        a whole number of code steps (a 12-bit sensor stored as 16 bits uses every 16th
        code; bins that are not multiples of the step would make a comb) covering the
        occupied range in at most ``bins`` bins. Float images: ``bins`` bins over their
        range.
    """
    img = np.asarray(image)
    nb = max(3, min(int(bins), MAX_BINS))
    if img.dtype == np.uint8 and nb == 256:
        import cv2

        counts = cv2.calcHist([np.ascontiguousarray(img)], [0], None, [256], [0, 256]).ravel()
        return Histogram(counts.astype(float), 0.0, 1.0)
    if img.dtype in (np.uint8, np.uint16):
        full = np.bincount(img.ravel(), minlength=256 if img.dtype == np.uint8 else 65536)
        occupied = np.nonzero(full)[0]
        lo, hi = int(occupied[0]), int(occupied[-1])
        step = int(np.gcd.reduce(np.diff(occupied))) if occupied.size > 1 else 1
        width = step * max(1, int(np.ceil((hi - lo + 1) / (step * nb))))
        n_out = max(1, int(np.ceil((hi - lo + 1) / width)))
        padded = np.zeros(n_out * width)
        padded[: hi - lo + 1] = full[lo : hi + 1]
        counts = padded.reshape(n_out, width).sum(axis=1)
        return Histogram(counts, lo + 0.5 * (width - step), float(width))
    lo, hi = float(np.nanmin(img)), float(np.nanmax(img))
    if not hi > lo:
        counts = np.zeros(nb)
        counts[0] = img.size
        return Histogram(counts, lo, 1.0)
    counts, edges = np.histogram(img, bins=nb, range=(lo, hi))
    width = float(edges[1] - edges[0])
    return Histogram(counts.astype(float), lo + 0.5 * width, width)


def _valley(s: NDArray[np.float64], a: int, b: int) -> int | None:
    """Eq. 22: the valley between peaks a < b, by AMPD on the negated segment S[a … b]."""
    if b - a < 2:
        return None
    seg = s[a : b + 1]
    minima = ampd(-seg, detrend=False)
    minima = minima[(minima > 0) & (minima < seg.size - 1)]
    if minima.size:
        c = a + int(minima[np.argmin(seg[minima])])
    else:
        # A flat-bottomed valley (e.g. empty bins between well separated modes) has no
        # strict minimum: take the middle of the bins at its lowest value.
        low = np.nonzero(seg == seg.min())[0]
        c = a + round(0.5 * float(low[0] + low[-1]))
    return c if a < c < b else None


def peaks_and_valley(
    counts: ArrayLike,
    *,
    valley_ratio: float = 0.5,
    min_scale: int = 2,
    smooth_bins: float = 1.0,
    significance: float = 5.0,
    min_mass: float = 5e-4,
) -> tuple[int, int, int] | None:
    """Eqs. 21–22: the two histogram peaks a < b by AMPD and the valley c between them.

    Parameters
    ----------
    counts : (N,) array_like
        The histogram S.
    valley_ratio : float
        A pair of peaks counts only when its valley is at most this fraction of the
        lower peak (a wiggle on the flank of a mode is a local maximum too, but no valley
        separates it from the mode).
    min_scale : int
        Smallest scale limit tried, bins.
    smooth_bins : float
        Gaussian smoothing of the counts before the search, bins (0: none). Counting
        noise makes ties and one-bin wiggles on a mode's flat top, and AMPD wants a
        strict maximum at every scale.
    significance : float
        The lower peak must stand above the valley by this many Poisson standard
        deviations, √s (the counts are counts: a tail bin of 3 beside one of 0 is noise).
    min_mass : float
        Each mode (the histogram on its side of the valley) must hold at least this
        fraction of all pixels.

    Returns
    -------
    (a, b, c) or None
        Bin indices of the two peaks and of the valley; None when no pair is found.

    Notes
    -----
    AMPD keeps the points that are local maxima at every scale up to its dominant scale
    λ; on a histogram whose lower mode lies within λ bins of the flank of the higher one
    it returns the higher mode only. The scalogram is therefore limited to N/2, N/4, …
    bins in turn (at least ``min_scale``) until two peaks separated by a valley appear:
    the largest scale that resolves the two modes. Among several peaks the highest is
    paired with the next highest that has such a valley with it. The valley is the
    lowest of the AMPD peaks of the negated segment S[a … b] (its minima), or the
    segment's minimum when AMPD finds none inside. The histogram is padded with zeros
    (a histogram is zero beyond its ends, and AMPD cannot see a peak within λ bins of
    an end otherwise) and not detrended (it has no baseline drift).
    """
    s = np.asarray(counts, dtype=float)
    if smooth_bins > 0:
        from scipy.ndimage import gaussian_filter1d

        s = gaussian_filter1d(s, smooth_bins, mode="constant")
    n = s.size
    pad = n // 2
    padded = np.pad(s, pad)
    scale = int(np.ceil(n / 2.0)) - 1
    while scale >= min(min_scale, n // 2):
        peaks = ampd(padded, detrend=False, max_scale=scale) - pad
        peaks = peaks[(peaks >= 0) & (peaks < n)]
        if peaks.size >= 2:
            by_height = peaks[np.argsort(s[peaks], kind="stable")[::-1]]
            first = int(by_height[0])
            for other in by_height[1:]:
                a, b = sorted((first, int(other)))
                c = _valley(s, a, b)
                if c is None:
                    continue
                low = min(s[a], s[b])
                mass = min(s[: c + 1].sum(), s[c + 1 :].sum()) / max(s.sum(), 1.0)
                if (
                    s[c] <= valley_ratio * low
                    and low - s[c] > significance * np.sqrt(low)
                    and mass >= min_mass
                ):
                    return a, b, c
        if scale <= 1:
            break
        scale //= 2
    return None


def otsu_index(counts: ArrayLike) -> int:
    """Otsu's threshold bin: maximises the between-class variance (Otsu 1979).

    Pixels in bins ≤ the returned index form the dark class.
    """
    p = np.asarray(counts, dtype=float)
    p = p / p.sum()
    i = np.arange(p.size)
    w0 = np.cumsum(p)
    mu = np.cumsum(p * i)
    mu_t = mu[-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        between = (mu_t * w0 - mu) ** 2 / (w0 * (1.0 - w0))
    between[~np.isfinite(between)] = -1.0
    return int(np.argmax(between))


def triangle_index(counts: ArrayLike) -> int:
    """Triangle threshold bin (Zack, Rogers & Latt 1977).

    The line from the histogram's highest bin to the far end of its longer tail; the
    threshold is the bin farthest below that line.
    """
    h = np.asarray(counts, dtype=float)
    nz = np.nonzero(h > 0)[0]
    lo, hi = int(nz[0]), int(nz[-1])
    peak = int(np.argmax(h))
    flip = (peak - lo) > (hi - peak)  # longer tail on the left: mirror
    if flip:
        h = h[::-1]
        peak = h.size - 1 - peak
        lo, hi = h.size - 1 - hi, h.size - 1 - lo
    end = hi
    x = np.arange(peak, end + 1, dtype=float)
    if x.size < 3:
        idx = peak
    else:
        x0, y0, x1, y1 = float(peak), h[peak], float(end), h[end]
        dist = (y0 - y1) * x + (x1 - x0) * h[peak : end + 1] - (x1 * y0 - x0 * y1)
        # Distance below the line (positive where the histogram dips under it).
        idx = peak + int(np.argmax(-dist))
    return int(h.size - 1 - idx) if flip else int(idx)


def ampd_threshold(
    image: ArrayLike | None = None, *, histogram: Histogram | None = None, bins: int = 256
) -> ThresholdResult:
    """The paper's threshold: AMPD peaks (eq. 21), AMPD valley between them (eq. 22).

    Falls back to Otsu's threshold, with a :class:`ThresholdWarning`, when the histogram
    does not show two peaks with a valley between them.

    Parameters
    ----------
    image : 2-D array_like, optional
        The (closed) image; or give ``histogram``.
    histogram : Histogram, optional
    bins : int, optional
        See :func:`grey_histogram`.
    """
    hist = histogram if histogram is not None else grey_histogram(image, bins=bins)
    found = peaks_and_valley(hist.counts)
    if found is None:
        idx = otsu_index(hist.counts)
        note = "the grey-level histogram does not show two peaks; Otsu's threshold used"
        warnings.warn(note, ThresholdWarning, stacklevel=2)
        return ThresholdResult(hist.level(idx + 0.5), "otsu", None, None, hist, note)
    a, b, c = found
    peaks = (hist.level(a), hist.level(b))
    return ThresholdResult(hist.level(c), "ampd", peaks, hist.level(c), hist)


def histogram_valleys(
    histogram: Histogram,
    *,
    smooth_bins: float = 2.0,
    valley_ratio: float = 0.5,
    min_mass: float = 5e-4,
    significance: float = 5.0,
) -> list[float]:
    """Grey levels of the valleys between neighbouring modes of a multimodal histogram.

    A marker near the rim puts three classes in one frame (part, background, marker):
    the paper's two-peak threshold splits only two of them. Here every pair of
    neighbouring peaks (``scipy.signal.find_peaks`` on the smoothed counts, each
    standing ``significance`` Poisson σ above its surroundings and holding at least
    ``min_mass`` of the pixels) gives the lowest point between them, when that is at most
    ``valley_ratio`` of the lower peak.
    """
    from scipy.ndimage import gaussian_filter1d
    from scipy.signal import find_peaks

    c = np.asarray(histogram.counts, dtype=float)
    s = gaussian_filter1d(c, smooth_bins, mode="constant") if smooth_bins > 0 else c
    padded = np.pad(s, 1)
    peaks, props = find_peaks(padded, prominence=1.0)
    peaks = peaks - 1
    prom = props["prominences"]
    keep = prom > significance * np.sqrt(np.maximum(s[peaks], 1.0))
    peaks = peaks[keep]
    total = max(float(c.sum()), 1.0)
    out: list[float] = []
    for a, b in itertools.pairwise(peaks):
        seg = s[a : b + 1]
        k = a + int(np.argmin(seg))
        if s[k] > valley_ratio * min(s[a], s[b]):
            continue
        if min(c[a:k].sum(), c[k : b + 1].sum()) / total < min_mass:
            continue
        out.append(histogram.level(k))
    return out
