"""The plane of a photographed region from the photo alone (no depth), and whether to trust it.

Five cues, each judged on its own evidence:

- Straight edges. Man-made surfaces (tiles, planks, bricks, paving) carry two families of lines that are parallel on
  the plane; in the photo each family meets at a vanishing point, and the line through the two points (the vanishing
  line l) fixes the plane's orientation: n ~ K^T l. The homography that sends l back to infinity removes all of the
  perspective; what it leaves is an affine map (scale, aspect, shear), which the coarse rectification tolerates (the
  measure is the non-affine residual). That homography does not depend on the intrinsics, so a wrong field of view
  changes only the output's aspect, not its residual (measured in docs/RECTIFY.md). The points: RANSAC over
  hypotheses of two directions orthogonal on the plane (a pair of segments gives the first point, one more segment on
  the first point's orthogonal image line the second; the line through them must miss the region, as a plane's
  horizon does, so edges of wavy grain that meet inside the region cannot win), scored by the length of the
  segments that point at them; the two families must hold MIN_FAMILY_SHARE of the region's edges;
  collinear pieces are merged into lines (a grout line broken at every tile is one long, precise line); each point
  is refined on its own lines without the orthogonality (geometric error, robust loss). The family whose lines run
  across the region then has its point focused: moved, among points near it (`focus_near`), to where the grey
  profile along its lines is sharpest (`focused_vp`), since wood grain a few degrees off the seams joins their
  family and pulls the line fit, while only the seams line up from the seams' own point.
- Texture elements. Blobs against the local mean (dots, studs, perforations): on the right plane their second
  moments G C G^T (G: the local Jacobian image -> plane) are alike; the estimate is the normal that makes them most
  alike (log-Euclidean spread). Random elements (chips, fibres) are not alike on any plane and bias the fit without
  widening its bootstrap, so this cue counts only when the elements are alike (BLOB_ALIKE); where even the coarse
  scan's best plane leaves them far from alike (BLOB_SCAN_UNALIKE) the fit is not refined.
- One family and its courses, for steep bricks: the head joints that would give the second vanishing point are a
  few pixels long, but the courses' point stays within about 1 degree. The normals through it are a 1-D family; the
  member is fixed by the courses' even spacing on the plane. The region's grey levels are averaged along the lines
  through the point (a 1-D profile across them: head joints and mortar double edges wash out or become the period's
  shape), binned by where each line meets a transversal (t); equally spaced lines on the plane sit evenly in
  s = t / (1 + c t) for one c, found by the strongest single frequency of a non-uniform DFT of the bins at their s
  (each bin weighted alike, so the stretched near side cannot fake a rhythm). Wood grain also has a rhythm, not
  periodic on the plane: a fit at the search's edge, or without a second harmonic (sharp joints have one, grain
  almost none: COURSE_HARMONIC), declines. Bootstrap: the family's segments and chunks of the region along the
  lines. Tried only when neither the edges nor the blobs pass, before the texture gradient.
- One periodic rhythm (weaves, knits, meshes: threads a few pixels wide, too fine and too many for the edges and
  alike in every direction to the blobs). Windows of FREQ_WINDOW pixels (every quarter window) give the frequency of
  their spectrum's strongest peak, refined between the bins. A plane wave f on the plane is the image wave J^T f
  near a pixel (J: the local Jacobian image -> plane), so on the right plane J^-T w is one frequency in every
  window; the estimate is the normal that makes them most alike (Cauchy loss of the relative deviations: windows
  whose peak is another rhythm, a harmonic or the other threads, cost a bounded amount). Most windows must agree
  (FREQ_AGREE within FREQ_INLIER): stone, grain and joints have a strongest frequency in every window too, but a
  different one, and decline. Where they disagree, the peaks by power times frequency are read again (a slight blur
  hides a weave's threads behind a coarser rhythm), as the rhythm's own turn only: that reading neither sharpens
  nor arbitrates other cues. Bootstrap: window-sized clusters of the windows. Tried after the courses.
- Texture gradient (shape from texture), for stochastic textures (chips, fibres, stone). Small overlapping windows
  give the autocorrelation of the texture; those in each of about TEXTURE_BLOCKS x TEXTURE_BLOCKS blocks are pooled
  and the second moments C of the pooled central lobe measured. The photo near a point is T(J x) (J: the local
  Jacobian image -> plane), so on the right plane J C J^T is alike in every block of a homogeneous texture; the
  estimate is the normal that makes them most alike (log spread after whitening by their mean, so only the change
  across the region counts). Where a block's lobe is near the pixels' own size it shows the pixels, not the plane,
  and the block is left out (MIN_LOBE); with fewer than MIN_BLOCKS left the cue declines. Where the texture is also
  isotropic on that plane (its mean lobe nearly round: TEXTURE_ISOTROPIC), a second fit asks the lobes to be alike
  and round, a foreshortening cue far sharper on steep planes; it replaces the first when the two agree and it
  predicts a smaller residual. Where neither is trusted, or where far blocks were left out (those left span too
  little of the region's depth for the gradient), only the isotropic fit from the coarse scan may decide, and only
  where the texture is round in its median block on that plane (BLOCK_ROUND): a texture elongated in different
  directions can have a round mean on a wrong plane, not round blocks. The least precise cue (0.2 to 5.0 degrees,
  median 2.6, on the benchmark's terrazzo): it is tried only when no other cue is trusted.

Trust (`_judged`): the bootstrap spread of the estimate (resampled lines, blobs or windows), turned into the
residual it would leave on a grid regular on the estimated plane, must be clearly below the residual of leaving the
region as it is (TRUST_RATIO); the lines cue also needs enough segments in both families, refined directions still
near orthogonal, and the vanishing line outside the region. When the lines and the blobs both pass they must
agree (the lines then decide: a camera's blur or tone curve biases the elements' shapes, not straight edges), or a
third trusted cue (the rhythm, else the courses) must side with exactly one of them (`arbitrated`).
Neither passing: the courses, then the rhythm, then the texture gradient. Otherwise the region is left untouched,
with the reason. A trusted edges or blobs estimate looser than SHARPEN_ABOVE_DEG also asks the rhythm, then the
courses; one that agrees with it and predicts a smaller residual replaces it (`sharpened`); so does a trusted,
sharper rhythm that disagrees; any other trusted third cue that disagrees, and measured the plane apart from the
estimate's evidence (not the courses against the edges, whose vanishing point they share), leaves it untrusted
unless either plane would do. Trusted courses looser than that ask the rhythm alike (a weave's threads can line up
as courses).
The texture gradient's bootstrap resamples window-sized clusters of its overlapping windows; it cannot see
unevenness of the texture itself at the region's scale, so it can be overconfident (on the benchmark its 90th
percentile is below the error in 2 of 9 cases; docs/RECTIFY.md). The courses' stated uncertainty was above the
error in all 7 benchmark cases they decided (errors 0.8 to 3.7 degrees).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from functools import cached_property, partial
from typing import Any

import cv2
import numpy as np
from scipy.optimize import least_squares, minimize

from mate_engine.geometry.camera import Intrinsics

WORK_EDGE = 512  # the line detector runs on a copy whose longest edge is this (long edges need no more)
MIN_SEGMENT = 12.0  # work pixels
VP_ANGLE_TOL = math.radians(3.0)  # a segment supports a vanishing point when it points at it within this angle
RANSAC_TRIALS = 400
MIN_FAMILY = 12  # segments per family before a vanishing point counts
MIN_LINES = 4  # distinct straight lines per family (collinear segments merged)
# the weaker family's segments over the stronger's, at least: a dozen beside hundreds are as likely a chance
# alignment among the strong family's clutter (real facades, docs/RECTIFY.md); the courses cue then decides alone
MIN_FAMILY_BALANCE = 0.08  # 22 beside 303 (7%) on a facade rectified 26 degrees off; the next, 9.9%, is 3.6 off
GRAZING = 0.05  # the region's nearest depth over its farthest, at least (20:1): farther is a grazing view
MIN_FAMILY_SHARE = 0.3  # of the region's edge length the two families must hold: else its edges run every way
MERGE_TOL = 1.5  # work pixels: segments this close to one line at both ends are one line
ORTHOGONAL_TOL_DEG = 10.0  # refined directions must stay this near orthogonal (loose: the FOV is a guess)
# Two directions square on a plane seen at tilt t are at least 2 atan(cos t) apart in the image (a grid at 45 degrees
# to the tilt is the closest case): families closer than that at the region's centre would need the plane seen past
# 75 degrees there; on real photos they are one texture's streaks (docs/RECTIFY.md), not a grid.
MIN_FAMILIES_APART_DEG = 2.0 * math.degrees(math.atan(math.cos(math.radians(75.0))))
BOOTSTRAP = 24  # resamples of the inliers for the estimate's spread
# the family whose merged lines run farthest across the region (their length-weighted mean length over the region's
# diameter), where that is at least this much, has its vanishing point focused on the grey profile along its lines:
# seams, bed joints, grout (0.34 to 0.66 on the benchmark). Not a family of short, staggered pieces (head joints,
# board ends: 0.03 to 0.34), whose profile a point that lines some pieces up with other edges sharpens more than
# their own point does
FOCUS_SPAN = 0.35
FOCUS_LINES = 10  # the family's longest merged lines, whose pairwise crossings are candidate points of the focus
FOCUS_MAX_DEG = 10.0  # a candidate this near the lines' point counts (directions through the camera) ...
# ... and so does one that turns the family's lines at most this within the region (at its bounding box's corners
# and centre), which reaches far points a direction's angle does not: planks at 15 degrees through a camera had the
# seams' point 11 to 13 degrees off the fitted one, 4.4 to 4.9 degrees of turn, while the diagonals of a running
# bond, sharper than the bed joints' own point, lie 9 to 10 degrees of turn away
FOCUS_TURN_DEG = 5.0
FOCUS_SCAN_STEP_DEG = 0.25  # the scan along the points square to the other family's, in degrees of the lines' turn
# the focused point must keep this share of the family's line length pointing at it (within VP_ANGLE_TOL): the
# seams' point kept 0.48 to 0.89 on planks through a camera, where grain holds much of the family; points that line
# up a running bond's staggered head joints diagonally, sharper than the bed joints' own, kept 0.01 to 0.24
FOCUS_SUPPORT = 0.4
FOCUS_PIXELS = 10_000  # region pixels the focus's profiles bin (an even subsample of `course_pixels`)
PREDICT_GRID = 12  # grid steps across the region for the predicted residual (like the benchmark's dot grid)
TRUST_RATIO = 0.5  # rectify when the predicted residual is at most this share of leaving the region as it is
# and never by a plane known no better than this (90th percentile of the resampled planes' angle to it): the ratio
# is taken under the estimate, and a steep one (72.7 +- 27.7 degrees, terrazzo tilted 45 under a tone curve)
# predicts so much for leaving the region as it is that even a 1.07 residual passes; trusted decisions on the
# benchmark and the renders of real materials are known within 9.5 degrees
MAX_UNCERTAINTY_DEG = 15.0
HEAD_ON = 0.01  # predicted residual of leaving the region as it is, below which there is nothing to remove
SEED = 0
BLOB_EDGE = 1024  # texture elements are found on a copy whose longest edge is at most this
BLOB_CONTRAST = 8.0  # grey levels above (or below) the local mean that make a blob pixel, at least
# and at least this many times the photo's noise (`noise_level`): a sensor's noise at 8 levels makes specks of its
# own, round in the image, which the elements' fit then reads as a plane seen nearly head-on
BLOB_NOISE_MULTIPLE = 3.0
MIN_BLOB_AREA = 12  # pixels on that copy: smaller blobs have no measurable shape
MAX_BLOB_SHARE = 0.02  # of the region: a larger blob is background, not an element
MIN_BLOBS = 30
BLOB_TRIM = 0.8  # share of the blobs (nearest the median shape) the spread is measured on
BLOB_BOOTSTRAP = 8
BLOB_AZIMUTHS = 24  # directions of the coarse scan (tilts every 5 degrees)
BLOB_STARTS = 4  # refined starts from the coarse scan
# Nelder-Mead's first simplex in (p, q) = tan(tilt) (cos, sin)(azimuth): this step times (1 + tan(tilt)), about a
# third of a scan cell. SciPy's own steps a coordinate by 5% of itself, so a start on an axis (p or q 0, as a quarter
# of the scan's directions are) gave a flat simplex that could never leave that axis.
SIMPLEX_STEP = 0.03
BLOB_ALIKE = 0.02  # the blobs' spread on the plane (log-Euclidean, squared) must be below this: alike elements
# the coarse scan's best spread above which the elements are declined unrefined: on the benchmark's alike cases
# (refined below BLOB_ALIKE) the scan's best was at most 0.11, on its chips, bricks, planks and weaves 0.44 and up
BLOB_SCAN_UNALIKE = 0.5
MAX_BLOBS = 400  # a deterministic subsample beyond this (speed; the shape statistics need no more)
AGREEMENT_DEG = 1.0  # two trusted cues must agree within this plus both uncertainties
SHARPEN_ABOVE_DEG = 1.0  # a trusted edges or blobs estimate less certain than this asks the rhythm and the courses
TEXTURE_EDGE = 640  # the texture windows are cut from a copy whose longest edge is at most this
TEXTURE_WINDOW = 32  # work pixels a side (windows every half of this): small enough for steep, narrow regions
TEXTURE_BLOCKS = 6  # blocks across the region's longer side, each pooling the windows in it
LOBE_LEVEL = 0.5  # the autocorrelation's central lobe: the part above this share of its peak
MIN_WINDOW_CONTRAST = 3.0  # grey-level standard deviation below which a window is plain (no texture to measure)
MIN_BLOCKS = 6
MIN_LOBE = 0.6  # work pixels: the narrowest lobe's minor radius (sqrt of its smaller moment) must exceed this
# share of the blocks (nearest the mean shape) the spread is measured on: of 18 to 36 blocks, 0.85 leaves out one or
# two more than 0.9 did, and moved every texture decision on the renders of real materials closer to the truth
# (docs/RECTIFY.md, "Trimming the texture's blocks")
TEXTURE_TRIM = 0.85
TEXTURE_BOOTSTRAP = 12
# the mean lobe's anisotropy on the homogeneity fit's plane (`texture_shape_costs`' anisotropy)
# at most this, about 25% between its axes, for the texture to be taken as isotropic: chips and grains, not bricks,
# planks or threads (0.25 to 1.6 on the benchmark's head-on bricks and weave; at most 0.05 on its terrazzo wherever
# the first fit is within 10 degrees)
TEXTURE_ISOTROPIC = 0.1
# the isotropic fit started from the coarse scan decides only where the median block's lobe is this round on its
# plane (at most 0.014 on the benchmark's terrazzo where it is within 2.2 degrees; at least 0.023 on every held-out
# and training render of real materials, whose fits were 5 to 90 degrees off)
BLOCK_ROUND = 0.015
TEXTURE_BOOT_XATOL = 1e-3  # the isotropic fit's bootstrap refits' tolerance in tan(tilt) (about 0.06 degrees)
COURSE_LINES = 8  # distinct lines in the strong family before its courses are measured
COURSE_PIXELS = 60_000  # region pixels binned into the course profile (an even subsample beyond this)
COURSE_BINS = 384  # bins across the courses at most (the non-uniform DFT's cost grows with their square)
COURSE_C = 0.6  # the 1-D perspective searched: scale across the region changing at most (1.6 / 0.4)^2 = 16 fold
COURSE_HARMONIC = 0.18  # the second harmonic's power over the fundamental's, at least: sharp joints, not grain
# ... or the family's own lines on the rhythm's lattice, this concentrated (length-weighted, 1 = every line on it):
# evenly spaced seams whose grey profile is soft (denim's quilting, 0.93 to 0.96; wood grain at most 0.37, marble's
# veins 0.67 in docs/RECTIFY.md)
COURSE_LATTICE = 0.85
COURSE_EDGE = 0.05  # a fit this near the end of the search is the search's edge, not a measurement
COURSE_CHUNKS = 8  # chunks of the region along the lines, the bootstrap's units
COURSE_BOOTSTRAP = 12
FREQ_WINDOW = 64  # work pixels a side: several periods of a weave's threads, narrow enough for steep regions
FREQ_PAD = 2  # the FFT zero padded to twice the window: half-bin steps for the peak's parabola
FREQ_LOW = 2.5  # cycles a window: below this the spectrum is the window's shading, not the texture's rhythm
FREQ_MAX_WINDOWS = 240  # the windows' step is widened beyond this (the FFTs' cost; the fit needs no more)
FREQ_MIN_WINDOWS = 24
FREQ_SCALE = 0.02  # relative frequency deviation at which the robust (Cauchy) loss turns
FREQ_INLIER = 0.05  # a window agrees when its plane frequency is within this share of the common one
FREQ_AGREE = 0.7  # share of the windows that must agree: one periodic rhythm, not stone or grain
FREQ_BOOTSTRAP = 12
FREQ_SCAN_WINDOWS = 60  # windows the first fit of the plane is computed on
FREQ_EARLY = 0.2  # that fit's agreement may fall this far short of FREQ_AGREE before the cue gives up on it
FREQ_BOOT_XATOL = 1e-3  # the bootstrap refits' tolerance in tan(tilt)


# ---------------------------------------------------------------------------------------------------------------
# Vanishing points of the region's straight edges


@dataclass(frozen=True)
class Blobs:
    """Texture elements inside the region, in full-image pixels."""

    u: np.ndarray  # N centroid x
    v: np.ndarray  # N centroid y
    cov: np.ndarray  # Nx2x2 second moments of their pixels (pixels^2)


@dataclass(frozen=True)
class Segments:
    """Line segments inside the region, in full-image pixels."""

    p: np.ndarray  # Nx2 one end
    q: np.ndarray  # Nx2 the other end

    @property
    def lines(self) -> np.ndarray:
        """Nx3 homogeneous lines through the ends (unit normal part)."""
        a = np.c_[self.p, np.ones(len(self.p))]
        b = np.c_[self.q, np.ones(len(self.q))]
        line = np.cross(a, b)
        return line / np.linalg.norm(line[:, :2], axis=1, keepdims=True)

    def subset(self, keep: np.ndarray) -> Segments:
        return Segments(self.p[keep], self.q[keep])

    @property
    def length(self) -> np.ndarray:
        return np.linalg.norm(self.q - self.p, axis=1)


def region_segments(image: np.ndarray, mask: np.ndarray) -> Segments:
    """Straight edges (FastLineDetector on a WORK_EDGE copy) lying inside the mask."""
    h, w = mask.shape
    scale = min(1.0, WORK_EDGE / max(h, w))
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    small_mask = mask
    if scale < 1.0:
        gray = cv2.resize(gray, size, interpolation=cv2.INTER_AREA)
        small_mask = cv2.resize(mask.astype(np.uint8), size, interpolation=cv2.INTER_AREA) > 0
    inside = cv2.erode(small_mask.astype(np.uint8), np.ones((5, 5), np.uint8), borderValue=0) > 0
    found = cv2.ximgproc.createFastLineDetector(int(MIN_SEGMENT)).detect(gray)
    if found is None:
        return Segments(np.zeros((0, 2)), np.zeros((0, 2)))
    seg = found.reshape(-1, 4).astype(np.float64)
    ends = np.clip(np.round(seg).astype(int), 0, [size[0] - 1, size[1] - 1, size[0] - 1, size[1] - 1])
    keep = inside[ends[:, 1], ends[:, 0]] & inside[ends[:, 3], ends[:, 2]]
    seg = (seg[keep] + 0.5) / scale - 0.5
    return Segments(seg[:, :2], seg[:, 2:])


def vp_support(segments: Segments, vp: np.ndarray) -> np.ndarray:
    """N: the angle (radians, in [0, pi/2]) between each segment and the direction from its midpoint to `vp`."""
    mid = (segments.p + segments.q) / 2
    d = segments.q - segments.p
    to_vp = vp[:2][None, :] - mid * vp[2]  # homogeneous: a point at infinity gives its direction
    cross = d[:, 0] * to_vp[:, 1] - d[:, 1] * to_vp[:, 0]
    dot = np.sum(d * to_vp, axis=1)
    return np.abs(np.arctan2(np.abs(cross), np.abs(dot)))


def refine_vp(segments: Segments, start: np.ndarray, scale: float) -> np.ndarray:
    """3: the vanishing point that best explains `segments` (a family), from `start`: least squares of each
    segment's end-point distance to the line through its midpoint and the point (the usual geometric error; long
    segments weigh more by construction). Homogeneous, on the sphere in coordinates divided by `scale`."""
    mid = (segments.p + segments.q) / 2
    mid_h = np.c_[mid / scale, np.ones(len(mid))]
    end = segments.p / scale
    v0 = start * np.array([1.0 / scale, 1.0 / scale, 1.0])
    v0 /= np.linalg.norm(v0)
    basis = np.linalg.svd(v0[None, :])[2][1:]  # 2x3: the tangent plane of the sphere at v0

    def point(ab: np.ndarray) -> np.ndarray:
        v = v0 + ab @ basis
        return v / np.linalg.norm(v)

    def residuals(ab: np.ndarray) -> np.ndarray:
        lines = np.cross(mid_h, point(ab))
        return (lines[:, 0] * end[:, 0] + lines[:, 1] * end[:, 1] + lines[:, 2]) / np.maximum(
            np.linalg.norm(lines[:, :2], axis=1), 1e-12
        )

    # robust: a wrong segment among the inliers must not drag the point (soft L1 beyond ~1 work pixel)
    fit = least_squares(residuals, np.zeros(2), loss="soft_l1", f_scale=1.0 / WORK_EDGE, xtol=1e-10)
    v = point(fit.x) * np.array([scale, scale, 1.0])
    return v / np.linalg.norm(v)


def initial_vp(lines: np.ndarray, weights: np.ndarray, scale: float) -> np.ndarray:
    """3: the homogeneous point nearest (weighted algebraic least squares) to `lines` (Mx3 in pixels), in
    coordinates divided by `scale` (else the offset term dominates); the start of `refine_vp`."""
    conditioned = lines * np.array([1.0, 1.0, 1.0 / scale])
    _, _, vt = np.linalg.svd(conditioned * weights[:, None])
    vp = vt[-1] * np.array([1.0, 1.0, 1.0 / scale])
    return vp / np.linalg.norm(vp)


def merge_collinear(segments: Segments, tol: float) -> Segments:
    """Join the segments that lie on one straight line (within `tol` pixels at both ends) into one segment spanning
    them: a grout line broken at every tile is one long, precise line, not many short, noisy ones. Longest first;
    each group's line is the total-least-squares fit to its ends, weighted by length."""
    n = len(segments.p)
    used = np.zeros(n, bool)
    length = segments.length
    out_p, out_q = [], []
    for k in np.argsort(-length):
        if used[k]:
            continue
        origin = (segments.p[k] + segments.q[k]) / 2
        direction = (segments.q[k] - segments.p[k]) / max(length[k], 1e-12)
        group = np.zeros(n, bool)
        group[k] = True
        for _ in range(3):
            normal = np.array([-direction[1], direction[0]])
            near = (np.abs((segments.p - origin) @ normal) < tol) & (np.abs((segments.q - origin) @ normal) < tol)
            group = (near & ~used) | group
            pts = np.concatenate([segments.p[group], segments.q[group]])
            wts = np.concatenate([length[group], length[group]])
            origin = (pts * wts[:, None]).sum(axis=0) / wts.sum()
            centred = (pts - origin) * np.sqrt(wts)[:, None]
            direction = np.linalg.svd(centred, full_matrices=False)[2][0]
        used |= group
        ends = np.concatenate([segments.p[group], segments.q[group]])
        t = (ends - origin) @ direction
        out_p.append(origin + t.min() * direction)
        out_q.append(origin + t.max() * direction)
    if not out_p:
        return Segments(np.zeros((0, 2)), np.zeros((0, 2)))
    return Segments(np.array(out_p), np.array(out_q))


def _gather(segments: Segments, left: np.ndarray, vp: np.ndarray) -> np.ndarray:
    return left & (vp_support(segments, vp) < VP_ANGLE_TOL)


def region_box(mask: np.ndarray) -> tuple[float, float, float, float]:
    """(x0, y0, x1, y1): the bounding box of the region's pixels."""
    ys, xs = np.nonzero(mask)
    return float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max())


def _in_box(vp: np.ndarray, box: tuple[float, float, float, float] | None) -> bool:
    """Whether the homogeneous point `vp` lies in `box` (never, for a point at infinity)."""
    if box is None or abs(vp[2]) <= 1e-9 * float(np.abs(vp[:2]).max()):
        return False
    x, y = vp[0] / vp[2], vp[1] / vp[2]
    return box[0] <= x <= box[2] and box[1] <= y <= box[3]


def _horizon_misses(line: np.ndarray, region_h: np.ndarray) -> bool:
    """Whether the image line `line` (homogeneous 3) misses the region (`region_h`, Mx3 homogeneous pixels) as a
    plane's vanishing line must: the region on one side, its depth ratio (p . l, up to scale) within GRAZING."""
    side = region_h @ line
    lo, hi = float(side.min()), float(side.max())
    if hi <= 0.0:
        lo, hi = -hi, -lo
    return lo > GRAZING * hi


def find_vps(
    segments: Segments,
    intrinsics: Intrinsics,
    rng: np.random.Generator,
    box: tuple[float, float, float, float] | None = None,
    pix: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """Two vanishing points of directions orthogonal on the plane (bricks, tiles, planks, weave have them): RANSAC
    over (a pair of segments for the first, one segment on the first's orthogonal line for the second), scored by
    the inlier length of both families, then each refined by least squares on its own inliers. A hypothesis with a
    point inside `box` (the region's bounding box), or whose vanishing line crosses or grazes the region (`pix`,
    Mx2 region pixels; `_horizon_misses`), is skipped: lines parallel on a plane meet on its horizon, which lies
    outside the plane's image, so such points are the meeting of unrelated edges (the wavy grain of wood).

    -> (vp1 3, vp2 3, inliers1 N bool, inliers2 N bool) in pixels, or None. The orthogonality only picks the
    hypothesis; the refinement drops it, so a wrong field of view does not bend the vanishing line."""
    n = len(segments.p)
    if n < 2 * MIN_FAMILY:
        return None
    lines = segments.lines
    length = segments.length
    k_inv = np.linalg.inv(intrinsics.K)
    probs = length / length.sum()
    everything = np.ones(n, bool)
    best: tuple[float, np.ndarray, np.ndarray] | None = None
    region_h = None if pix is None else np.c_[pix, np.ones(len(pix))]
    for _ in range(RANSAC_TRIALS):
        i, j, k = rng.choice(n, size=3, replace=False, p=probs)
        vp1 = np.cross(lines[i], lines[j])
        if not np.any(vp1):
            continue
        d1 = k_inv @ vp1
        ortho = k_inv.T @ d1  # the image line of vanishing points orthogonal to d1
        vp2 = np.cross(ortho, lines[k])
        if not np.any(vp2) or _in_box(vp1, box) or _in_box(vp2, box):
            continue
        if region_h is not None and not _horizon_misses(np.cross(vp1, vp2), region_h):
            continue
        in1 = _gather(segments, everything, vp1)
        in2 = _gather(segments, ~in1, vp2)
        if in1.sum() < MIN_FAMILY or in2.sum() < MIN_FAMILY:
            continue
        score = float(length[in1].sum() + length[in2].sum())
        if best is None or score > best[0]:
            best = (score, vp1, vp2)
    if best is None:
        return None
    _, vp1, vp2 = best
    for _ in range(3):  # refit each family alone and re-gather
        in1 = _gather(segments, everything, vp1)
        in2 = _gather(segments, ~in1, vp2)
        if in1.sum() < MIN_FAMILY or in2.sum() < MIN_FAMILY:
            return None
        scale = float(max(intrinsics.width, intrinsics.height))
        vp1 = refine_vp(segments.subset(in1), initial_vp(lines[in1], length[in1], scale), scale)
        vp2 = refine_vp(segments.subset(in2), initial_vp(lines[in2], length[in2], scale), scale)
    return vp1, vp2, in1, in2


def find_one_vp(
    segments: Segments,
    intrinsics: Intrinsics,
    rng: np.random.Generator,
    box: tuple[float, float, float, float] | None = None,
) -> tuple[np.ndarray, np.ndarray] | None:
    """The one vanishing point with the most segment length pointing at it (RANSAC over pairs of segments, none
    inside `box`, as in `find_vps`), refined on its inliers: for a steep view where the second family is too short
    for `find_vps`.
    -> (vp 3, inliers N bool) in pixels, or None."""
    n = len(segments.p)
    if n < MIN_FAMILY:
        return None
    lines, length = segments.lines, segments.length
    probs = length / length.sum()
    everything = np.ones(n, bool)
    best: tuple[float, np.ndarray] | None = None
    for _ in range(RANSAC_TRIALS):
        i, j = rng.choice(n, size=2, replace=False, p=probs)
        vp = np.cross(lines[i], lines[j])
        if not np.any(vp) or _in_box(vp, box):
            continue
        score = float(length[_gather(segments, everything, vp)].sum())
        if best is None or score > best[0]:
            best = (score, vp)
    if best is None:
        return None
    vp = best[1]
    scale = float(max(intrinsics.width, intrinsics.height))
    for _ in range(3):
        inliers = _gather(segments, everything, vp)
        if inliers.sum() < MIN_FAMILY:
            return None
        vp = refine_vp(segments.subset(inliers), initial_vp(lines[inliers], length[inliers], scale), scale)
    return vp, _gather(segments, everything, vp)


def normal_from_vps(vp1: np.ndarray, vp2: np.ndarray, intrinsics: Intrinsics) -> np.ndarray | None:
    """The plane normal whose vanishing line passes through both points: n ~ K^T (vp1 x vp2), facing away."""
    line = np.cross(vp1, vp2)
    n = intrinsics.K.T @ line
    norm = np.linalg.norm(n)
    if norm < 1e-12:
        return None
    n /= norm
    return n if n[2] >= 0 else -n


# ---------------------------------------------------------------------------------------------------------------
# Plane -> homography, predicted residual


def tilt_of(normal: np.ndarray) -> float:
    """Degrees: the tilt of the plane with unit `normal` (3, facing away from the camera) from head-on."""
    return math.degrees(math.acos(min(1.0, float(normal[2]))))


def plane_axes(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """In-plane unit axes following the image's right and down (as `planarity.fit_plane` chooses them): the
    `_plane_axes_many` of one normal."""
    x_axis, y_axis = _plane_axes_many(normal[None])[0]
    return x_axis, y_axis


def plane_homography(normal: np.ndarray, intrinsics: Intrinsics, along: np.ndarray | None = None) -> np.ndarray:
    """3x3: image pixels -> coordinates on the plane n . P = 1 along `plane_axes` (up to scale), or with the first
    axis along the direction `along` (3, camera frame; e.g. a family of the texture's lines, so that tiles come out
    square to the frame), pointing right."""
    x_axis, y_axis = plane_axes(normal)
    if along is not None:
        x_dir = along - (along @ normal) * normal
        if np.linalg.norm(x_dir) > 1e-9:
            x_dir = x_dir / np.linalg.norm(x_dir)
            x_axis = x_dir if x_dir @ x_axis >= 0 else -x_dir
            y_axis = np.cross(normal, x_axis)
    return np.stack([x_axis, y_axis, normal]) @ np.linalg.inv(intrinsics.K)


def apply_homography(h: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Nx2 -> Nx2."""
    q = np.c_[points, np.ones(len(points))] @ h.T
    return q[:, :2] / q[:, 2:3]


def region_pixels(mask: np.ndarray, count: int = 4096) -> np.ndarray:
    """Mx2 (x, y) float pixels: an even subsample of the region's pixels."""
    ys, xs = np.nonzero(mask)
    pick = np.linspace(0, len(xs) - 1, min(len(xs), count)).astype(int)
    return np.stack([xs[pick], ys[pick]], axis=1).astype(np.float64)


def region_grid(mask: np.ndarray, pix: np.ndarray, normal: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Mx2 pixels of a lattice that is regular on the plane `normal`, about PREDICT_GRID steps across the region
    (`pix`, from `region_pixels`), inside the mask: what the benchmark's dot grid would be if `normal` were true."""
    h = plane_homography(normal, intrinsics)
    plane = apply_homography(h, pix)
    lo, hi = plane.min(axis=0), plane.max(axis=0)
    step = float(max(hi - lo)) / PREDICT_GRID
    a, b = np.meshgrid(np.arange(lo[0], hi[0] + step, step), np.arange(lo[1], hi[1] + step, step))
    lattice = np.stack([a.ravel(), b.ravel()], axis=1)
    back = apply_homography(np.linalg.inv(h), lattice)
    inside = (
        (back[:, 0] >= 0) & (back[:, 0] <= mask.shape[1] - 1) & (back[:, 1] >= 0) & (back[:, 1] <= mask.shape[0] - 1)
    )
    back = back[inside]
    keep = mask[np.round(back[:, 1]).astype(int), np.round(back[:, 0]).astype(int)]
    return back[keep]


def nonaffine_residual(points: np.ndarray, truth: np.ndarray, mapped: np.ndarray) -> float:
    """RMS of what an affine fit truth -> mapped leaves, in units of the truth lattice's step (1 / PREDICT_GRID of
    the region): the benchmark's measure, predicted. points unused but for the count; truth, mapped: Mx2."""
    if len(points) < 6:
        return math.inf
    design = np.c_[truth, np.ones(len(truth))]
    coef, *_ = np.linalg.lstsq(design, mapped, rcond=None)
    residual = (mapped - design @ coef) @ np.linalg.inv(coef[:2])
    return float(np.sqrt(np.mean(np.sum(residual**2, axis=1))))


def predicted_residual(
    grid: np.ndarray, truth_normal: np.ndarray, used: np.ndarray | None, intrinsics: Intrinsics
) -> float:
    """The residual of rectifying by the plane `used` (None: not rectifying) if `truth_normal` is the truth, on the
    region lattice `grid` (pixels, regular on the true plane)."""
    true_h = plane_homography(truth_normal, intrinsics)
    truth = apply_homography(true_h, grid)
    step = float(max(truth.max(axis=0) - truth.min(axis=0))) / PREDICT_GRID
    truth = truth / max(step, 1e-30)
    mapped = grid if used is None else apply_homography(plane_homography(used, intrinsics), grid)
    return nonaffine_residual(grid, truth, mapped)


# ---------------------------------------------------------------------------------------------------------------
# The estimate and the decision


@dataclass(frozen=True)
class PlaneEstimate:
    """What the photo says about the region's plane, and the decision."""

    trusted: bool
    reason: str  # why (a sentence for the user)
    normal: np.ndarray | None = None  # 3, unit, camera frame, away from the camera
    tilt_deg: float | None = None  # angle between the normal and the optical axis
    uncertainty_deg: float | None = None  # 90th percentile of the bootstrap normals' angle to the estimate
    predicted_residual: float | None = None  # of rectifying, at the bootstrap's 90th percentile
    predicted_none: float | None = None  # of leaving the region as it is, if the estimate is right
    segments: tuple[int, int] = (0, 0)  # inliers of the two families
    cue: str | None = None  # "lines", "blobs", "courses", "frequency" or "texture": what the normal came from
    axis: np.ndarray | None = None  # 3: the texture's line family nearest the image's horizontal (lines, courses)
    blobs: int = 0  # texture elements used
    # what every cue measured on the way to this decision, in the order asked (`estimate_plane`; material.json)
    readings: tuple[CueReading, ...] = ()

    @property
    def head_on(self) -> bool:
        """Leaving the region as it is would leave almost nothing to remove (`predicted_none` under HEAD_ON)."""
        return self.predicted_none is not None and self.predicted_none < HEAD_ON

    def record(self) -> dict[str, object]:
        """JSON-ready evidence (material.json)."""
        out: dict[str, object] = {
            "trusted": self.trusted,
            "reason": self.reason,
            "cue": self.cue,
            "segments": list(self.segments),
            "blobs": self.blobs,
        }
        for key in ("tilt_deg", "uncertainty_deg", "predicted_residual", "predicted_none"):
            value = getattr(self, key)
            if value is not None:
                out[key] = round(float(value), 4)
        if self.readings:
            out["cues"] = [reading.record() for reading in self.readings]
        return out


@dataclass(frozen=True)
class CueReading:
    """One cue's verdict on a photo, kept beside the decision so that a user (or we) can see why every cue
    declined, not only the one the note names."""

    cue: str  # as PlaneEstimate.cue: "lines", "blobs", "courses", "frequency" (the rhythm) or "texture"
    trusted: bool
    reason: str
    tilt_deg: float | None
    uncertainty_deg: float | None

    @classmethod
    def of(cls, cue: str, estimate: PlaneEstimate) -> CueReading:
        return cls(cue, estimate.trusted, estimate.reason, estimate.tilt_deg, estimate.uncertainty_deg)

    def record(self) -> dict[str, object]:
        """JSON-ready (material.json's engine.rectify.plane.cues)."""
        out: dict[str, object] = {"cue": self.cue, "trusted": self.trusted, "reason": self.reason}
        for key in ("tilt_deg", "uncertainty_deg"):
            value = getattr(self, key)
            if value is not None and math.isfinite(value):
                out[key] = round(float(value), 2)
        return out


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(min(1.0, abs(float(a @ b)) / float(np.linalg.norm(a) * np.linalg.norm(b)))))


def line_outside_region(normal: np.ndarray, pix: np.ndarray, intrinsics: Intrinsics) -> bool:
    """Every region pixel (`pix`, Mx2) sees the plane in front of the camera (the vanishing line misses the region)."""
    depth = _rays(intrinsics, pix[:, 0], pix[:, 1]) @ normal
    return bool(depth.min() > GRAZING * depth.max())


def _judged(
    base: PlaneEstimate,
    boot: list[np.ndarray],
    mask: np.ndarray,
    pix: np.ndarray,
    intrinsics: Intrinsics,
    evidence: str,
) -> PlaneEstimate:
    """The bootstrap's spread turned into the predicted residuals, and the decision (module docstring)."""
    normal = base.normal
    assert normal is not None and base.tilt_deg is not None
    tilt = base.tilt_deg
    grid = region_grid(mask, pix, normal, intrinsics)
    none = predicted_residual(grid, normal, None, intrinsics)
    spread = [predicted_residual(region_grid(mask, pix, n, intrinsics), n, normal, intrinsics) for n in boot]
    spread_deg = [_angle_deg(n, normal) for n in boot]
    rect = float(np.quantile(spread, 0.9)) if spread else math.inf
    unc = float(np.quantile(spread_deg, 0.9)) if spread_deg else math.inf
    est = replace(base, uncertainty_deg=unc, predicted_residual=rect, predicted_none=none)
    if est.head_on:
        return replace(est, reason=f"the region is seen nearly head-on (tilt {tilt:.1f} degrees); nothing to remove")
    if not rect <= TRUST_RATIO * none:
        return replace(
            est,
            reason=f"the {evidence} estimate is too uncertain to help (tilt {tilt:.1f} +- {unc:.1f} degrees: "
            f"predicted residual {rect:.3f} against {none:.3f} untouched)",
        )
    if not unc <= MAX_UNCERTAINTY_DEG:
        return replace(
            est,
            reason=f"the {evidence} estimate is too uncertain to help (tilt {tilt:.1f} +- {unc:.1f} degrees: "
            f"the plane is not known within {MAX_UNCERTAINTY_DEG:.0f})",
        )
    return replace(est, trusted=True, reason=f"plane from {evidence}: tilt {tilt:.1f} +- {unc:.1f} degrees")


@dataclass(frozen=True)
class EdgeFamilies:
    """The region's straight edges and the two-point search over them (`find_vps`): what the edges and the courses
    cues both start from, found once per photo."""

    segments: Segments
    box: tuple[float, float, float, float]  # the region's bounding box
    found: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None  # find_vps' result
    after_search: Mapping[str, Any]  # the seeded generator's state after the search; each cue's draws continue it
    image: np.ndarray = field(repr=False, compare=False)  # HxWx3 uint8, the photo the edges were found in
    mask: np.ndarray = field(repr=False, compare=False)  # HxW bool, the region

    @cached_property
    def pixels(self) -> CoursePixels | None:
        """The region's `course_pixels`, taken once for the focus and the courses, and only when one of them asks."""
        return course_pixels(self.image, self.mask)

    def generator(self) -> np.random.Generator:
        """A generator in the state the search left (the bootstraps draw from it)."""
        rng = np.random.default_rng(SEED)
        rng.bit_generator.state = self.after_search
        return rng


def edge_families(image: np.ndarray, mask: np.ndarray, pix: np.ndarray, intrinsics: Intrinsics) -> EdgeFamilies:
    """The region's segments and the two vanishing points found among them. image: HxWx3 uint8; mask: HxW bool."""
    segments = region_segments(image, mask)
    rng = np.random.default_rng(SEED)
    box = region_box(mask)
    found = find_vps(segments, intrinsics, rng, box, pix)
    return EdgeFamilies(segments, box, found, rng.bit_generator.state, image, mask)


def profile_sharpness(pixels: CoursePixels, vp: np.ndarray) -> float:
    """The mean squared step between neighbouring bins of the grey profile along the lines through `vp` (3,
    homogeneous pixels; `course_profile`'s bins, about two a pixel across the lines). Straight lines that run across
    the region and are parallel on the plane (seams, joints, grout) all fall into single bins only when seen from
    their own vanishing point; from any other point each is smeared over several bins and the profile softens."""
    return float(profile_sharpnesses(pixels, vp[None, :])[0])


def profile_sharpnesses(pixels: CoursePixels, vps: np.ndarray) -> np.ndarray:
    """M: `profile_sharpness` from each of M points (Mx3), binned at once (the focus scores tens of candidates)."""
    t, _ = transversal_positions(pixels.points, pixels.points.mean(axis=0), vps)
    bins, count = course_bins(t)
    width = int(count.max())
    index = (bins + width * np.arange(len(vps))[:, None]).ravel()
    counts = np.bincount(index, minlength=width * len(vps)).reshape(len(vps), width)
    totals = np.bincount(index, np.tile(pixels.gray, len(vps)), minlength=width * len(vps)).reshape(len(vps), width)
    sharpness = np.zeros(len(vps))
    for m in range(len(vps)):
        ok = counts[m] >= 3
        if ok.sum() >= 2:
            sharpness[m] = float(np.mean(np.diff(totals[m][ok] / counts[m][ok]) ** 2))
    return sharpness


def line_turn_deg(box: tuple[float, float, float, float], vp: np.ndarray, points: np.ndarray) -> np.ndarray:
    """M degrees: the most the line through a point of the region turns when its vanishing point moves from `vp` to
    each of `points` (3 and Mx3, homogeneous pixels), over the corners and the centre of the region's bounding
    `box`. How far apart two points are for the lines they give, which an angle between directions is not (a far
    point can move tens of degrees and turn the lines by one)."""
    x0, y0, x1, y1 = box
    probes = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1], [(x0 + x1) / 2, (y0 + y1) / 2]])
    to_vp = vp[:2][None, :] - probes * vp[2]  # 5x2
    to_points = points[:, None, :2] - probes[None, :, :] * points[:, None, 2:3]  # Mx5x2
    cross = np.abs(to_vp[None, :, 0] * to_points[..., 1] - to_vp[None, :, 1] * to_points[..., 0])
    dot = np.abs(np.sum(to_vp[None] * to_points, axis=2))
    return np.degrees(np.arctan2(cross, dot)).max(axis=1)


def family_span(lines: Segments, box: tuple[float, float, float, float]) -> float:
    """How far a family's merged lines run across the region: their length-weighted mean length over the diagonal of
    the region's bounding box (`region_box`; FOCUS_SPAN)."""
    diameter = math.hypot(box[2] - box[0], box[3] - box[1])
    length = lines.length
    return float((length**2).sum() / length.sum() / diameter) if length.sum() > 0 and diameter > 0 else 0.0


def focus_near(
    box: tuple[float, float, float, float], vp: np.ndarray, points: np.ndarray, intrinsics: Intrinsics
) -> np.ndarray:
    """M bools: whether the focus may move a family's fitted point `vp` to each of `points` (3 and Mx3, homogeneous
    pixels): within FOCUS_MAX_DEG of it as directions, or turning the lines at most FOCUS_TURN_DEG within the
    region's `box`."""
    k_inv = np.linalg.inv(intrinsics.K)
    ray = k_inv @ vp
    near = np.array([_angle_deg(k_inv @ point, ray) <= FOCUS_MAX_DEG for point in points], dtype=bool)
    return near | (line_turn_deg(box, vp, points) <= FOCUS_TURN_DEG)


def focus_candidates(
    lines: Segments, vp: np.ndarray, other: np.ndarray, box: tuple[float, float, float, float], intrinsics: Intrinsics
) -> np.ndarray:
    """Mx3 candidate points for the focus of the family with `lines` and fitted point `vp`, each near it
    (`focus_near`, in the region's bounding `box`): `vp` itself, the crossings of the family's
    FOCUS_LINES longest lines, and a scan along the points whose direction is square to the `other` family's (the
    image line K^-T K^-1 other), every FOCUS_SCAN_STEP_DEG of the lines' direction at the region's centre. Where
    the longest lines are grain their crossings miss the seams' point; the scan finds it from the other family, whose
    short pieces (board ends, head joints) the grain does not join."""
    k_inv = np.linalg.inv(intrinsics.K)
    longest = lines.lines[np.argsort(-lines.length)[:FOCUS_LINES]]
    points = [vp] + [np.cross(longest[i], longest[j]) for i in range(len(longest)) for j in range(i + 1, len(longest))]
    centre = np.array([(box[0] + box[2]) / 2, (box[1] + box[3]) / 2, 1.0])
    square = k_inv.T @ (k_inv @ other)
    toward = vp[:2] - centre[:2] * vp[2]
    heading = math.atan2(float(toward[1]), float(toward[0]))
    for turn in np.arange(-FOCUS_TURN_DEG, FOCUS_TURN_DEG + 1e-9, FOCUS_SCAN_STEP_DEG):
        angle = heading + math.radians(float(turn))
        through = np.cross(centre, centre + np.array([math.cos(angle), math.sin(angle), 0.0]))
        points.append(np.cross(through, square))
    candidates = np.array([p for p in points if np.any(p)])
    return candidates[focus_near(box, vp, candidates, intrinsics)]


def focused_vp(
    pixels: CoursePixels,
    lines: Segments,
    vp: np.ndarray,
    other: np.ndarray,
    box: tuple[float, float, float, float],
    intrinsics: Intrinsics,
) -> np.ndarray:
    """3: the vanishing point near `vp` (a family's, from its `lines`; `other` the other family's, `box` the region's
    bounding box) from which the grey profile along the lines is sharpest (`profile_sharpness`): the best of the
    `focus_candidates`, refined by Nelder-Mead on the sphere of directions, kept only if still `focus_near` and
    still the family's point (FOCUS_SUPPORT of its lines' length pointing at it). The
    line fit weighs every gathered line, and wood grain a few degrees off the seams joins their family
    (docs/RECTIFY.md, "Focusing a family"); the profile is sharp only where the seams themselves line up."""
    k = intrinsics.K
    candidates = focus_candidates(lines, vp, other, box, intrinsics)
    start = np.linalg.inv(k) @ candidates[int(np.argmax(profile_sharpnesses(pixels, candidates)))]
    start /= np.linalg.norm(start)
    basis = np.linalg.svd(start[None, :])[2][1:]  # 2x3: the tangent plane of the sphere at the start

    def point(ab: np.ndarray) -> np.ndarray:
        d = start + ab @ basis
        return k @ (d / np.linalg.norm(d))

    step = 1e-3  # about 0.06 degrees: the profile's peak is a few tenths of a degree wide
    simplex = np.array([[0.0, 0.0], [step, 0.0], [0.0, step]])
    options = {"xatol": 1e-5, "fatol": 1e-9, "maxiter": 80, "initial_simplex": simplex}
    fit = minimize(lambda ab: -profile_sharpness(pixels, point(ab)), np.zeros(2), method="Nelder-Mead", options=options)
    best = point(fit.x)
    supported = float(lines.length[vp_support(lines, best) < VP_ANGLE_TOL].sum()) / float(lines.length.sum())
    if not focus_near(box, vp, best[None, :], intrinsics)[0] or supported < FOCUS_SUPPORT:
        return vp
    return best / np.linalg.norm(best)


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """3x3: the rotation taking the direction of `a` to that of `b` about their common perpendicular."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    axis = np.cross(a, b)
    sine, cosine = float(np.linalg.norm(axis)), float(a @ b)
    if sine < 1e-12:
        return np.eye(3)
    cross = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + cross + cross @ cross * ((1.0 - cosine) / sine**2)


def lines_estimate(
    image: np.ndarray, mask: np.ndarray, pix: np.ndarray, intrinsics: Intrinsics, edges: EdgeFamilies | None = None
) -> PlaneEstimate:
    """The plane from the vanishing points of the region's straight edges (`edges`, found here when None), judged."""
    edges = edges or edge_families(image, mask, pix, intrinsics)
    segments, found, rng = edges.segments, edges.found, edges.generator()
    if found is None:
        return PlaneEstimate(False, f"too few straight edges for two vanishing points ({len(segments.p)} segments)")
    vp1, vp2, in1, in2 = found
    counts = (int(in1.sum()), int(in2.sum()))
    share = float(segments.length[in1 | in2].sum() / segments.length.sum())
    if share < MIN_FAMILY_SHARE:  # chips, stone: two "families" of unrelated edges that happen to pass the checks
        return PlaneEstimate(
            False, f"the two edge families hold only {share:.0%} of the region's edges: they run every way",
            segments=counts,
        )  # fmt: skip
    if min(counts) < MIN_FAMILY_BALANCE * max(counts):
        return PlaneEstimate(
            False, f"one edge family is too weak beside the other ({counts[0]} and {counts[1]} segments)",
            segments=counts,
        )  # fmt: skip
    h, w = mask.shape
    tol = MERGE_TOL / min(1.0, WORK_EDGE / max(h, w))  # work pixels -> full-image pixels
    lines1, lines2 = merge_collinear(segments.subset(in1), tol), merge_collinear(segments.subset(in2), tol)
    if min(len(lines1.p), len(lines2.p)) < MIN_LINES:
        return PlaneEstimate(
            False, f"too few distinct straight lines ({len(lines1.p)} and {len(lines2.p)})", segments=counts
        )
    scale = float(max(w, h))
    fitted = refine_vp(lines1, vp1, scale), refine_vp(lines2, vp2, scale)
    checked = _vps_plane(fitted, pix, intrinsics, counts)
    if isinstance(checked, str):
        return checked_reason(checked, fitted, intrinsics, counts)
    points, base = fitted, checked
    focused = focused_family(edges, (lines1, lines2), fitted, intrinsics)
    if focused is not fitted:
        # the focus only sharpens a pair that passes its checks, and must leave it at least as square as the lines
        # did: the seams are square to the board ends on the plane, an alignment of other edges need not be
        sharper = _vps_plane(focused, pix, intrinsics, counts)
        if not isinstance(sharper, str) and _skew_deg(focused, intrinsics) <= _skew_deg(fitted, intrinsics):
            points, base = focused, sharper
    k, k_inv = intrinsics.K, np.linalg.inv(intrinsics.K)
    # each bootstrap refit is moved as the focus moved its family's point: the lines' spread, about the focused point
    moved = [_rotation_between(k_inv @ a, k_inv @ b) for a, b in zip(fitted, points, strict=True)]
    boot = []
    for _ in range(BOOTSTRAP):  # resample the lines: they are the independent measurements
        s1, s2 = rng.choice(len(lines1.p), len(lines1.p)), rng.choice(len(lines2.p), len(lines2.p))
        b1 = k @ (moved[0] @ (k_inv @ refine_vp(lines1.subset(s1), fitted[0], scale)))
        b2 = k @ (moved[1] @ (k_inv @ refine_vp(lines2.subset(s2), fitted[1], scale)))
        n = normal_from_vps(b1, b2, intrinsics)
        if n is not None:
            boot.append(n)
    return _judged(base, boot, mask, pix, intrinsics, f"{counts[0]} + {counts[1]} straight edges")


VanishingPair = tuple[np.ndarray, np.ndarray]


def _skew_deg(points: VanishingPair, intrinsics: Intrinsics) -> float:
    """How far from square on the plane the directions of two vanishing points are (degrees; the field of view
    enters, so only as a comparison or a loose check)."""
    k_inv = np.linalg.inv(intrinsics.K)
    return abs(90.0 - _angle_deg(k_inv @ points[0], k_inv @ points[1]))


def _vps_plane(
    points: VanishingPair, pix: np.ndarray, intrinsics: Intrinsics, counts: tuple[int, int]
) -> PlaneEstimate | str:
    """The untrusted plane of two families' vanishing points (3 each, homogeneous pixels), or why the pair fails
    the edges cue's checks: the directions square on the plane (within ORTHOGONAL_TOL_DEG), the families apart in
    the photo (MIN_FAMILIES_APART_DEG), the vanishing line clear of the region (`pix`, Mx2)."""
    vp1, vp2 = points
    normal = normal_from_vps(vp1, vp2, intrinsics)
    if normal is None:
        return "the two edge families meet at one point"
    k_inv = np.linalg.inv(intrinsics.K)
    skew = _skew_deg(points, intrinsics)
    centre = pix.mean(axis=0)
    apart = _angle_deg(vp1[:2] - centre * vp1[2], vp2[:2] - centre * vp2[2])  # the families' directions there
    if skew > ORTHOGONAL_TOL_DEG:
        return f"the two edge families are {90 - skew:.0f} degrees apart on the estimated plane, not square"
    if apart < MIN_FAMILIES_APART_DEG:
        return (
            f"the two edge families are only {apart:.0f} degrees apart in the photo: square only on a plane seen "
            "past 75 degrees"
        )
    if not line_outside_region(normal, pix, intrinsics):
        return "the estimated horizon crosses or grazes the region"
    tilt = tilt_of(normal)
    axis = level_axis(normal, (k_inv @ vp1, k_inv @ vp2))
    return PlaneEstimate(False, "", normal=normal, tilt_deg=tilt, segments=counts, cue="lines", axis=axis)


def checked_reason(
    reason: str, points: VanishingPair, intrinsics: Intrinsics, counts: tuple[int, int]
) -> PlaneEstimate:
    """The edges cue declined for `reason`, with the plane its points measured where they meet apart."""
    normal = normal_from_vps(points[0], points[1], intrinsics)
    if normal is None:
        return PlaneEstimate(False, reason, segments=counts)
    tilt = tilt_of(normal)
    return PlaneEstimate(False, reason, normal=normal, tilt_deg=tilt, segments=counts, cue="lines")


def focused_family(
    edges: EdgeFamilies, families: tuple[Segments, Segments], points: VanishingPair, intrinsics: Intrinsics
) -> VanishingPair:
    """`points` with the vanishing point of the family whose lines run farthest across the region (`family_span` in
    the bounding box of the region `edges` were found in, at least FOCUS_SPAN) focused on the grey profile along
    them (`focused_vp`); `points` itself where none does."""
    box = edges.box
    spans = [family_span(family, box) for family in families]
    index = int(np.argmax(spans))
    if spans[index] < FOCUS_SPAN:
        return points
    pixels = edges.pixels
    if pixels is None:
        return points
    step = max(1, len(pixels.gray) // FOCUS_PIXELS)
    few = CoursePixels(pixels.points[::step], pixels.gray[::step])
    focused = focused_vp(few, families[index], points[index], points[1 - index], box, intrinsics)
    return (focused, points[1]) if index == 0 else (points[0], focused)


def level_axis(normal: np.ndarray, directions: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """3, unit: of two directions square on the plane `normal` (a family of the texture's lines and the other, or
    the one across it), the one nearest the camera's x projected onto the plane: the output's x, so the texture
    comes out square to the frame without turning the region a quarter turn."""
    x_axis, _ = plane_axes(normal)
    units = [d / np.linalg.norm(d) for d in directions]
    return max(units, key=lambda d: abs(float(d @ x_axis)))


def estimate_plane(image: np.ndarray, mask: np.ndarray, intrinsics: Intrinsics) -> PlaneEstimate:
    """The region's plane from its straight edges and from its texture elements, and whether to trust it (module
    docstring): a cue that passes its own test is used; when both pass they must agree; when neither does, the
    texture gradient; else the more telling reason for leaving the region as it is. The result's `readings` hold
    every cue asked, in order.

    image: HxWx3 uint8; mask: HxW bool."""
    readings: list[CueReading] = []

    def read(cue: str, measure: Callable[[], PlaneEstimate]) -> PlaneEstimate:
        estimate = measure()
        readings.append(CueReading.of(cue, estimate))
        return estimate

    decision = _decided(image, mask, intrinsics, read)
    return replace(decision, readings=tuple(readings))


Reader = Callable[[str, Callable[[], PlaneEstimate]], PlaneEstimate]


def _decided(image: np.ndarray, mask: np.ndarray, intrinsics: Intrinsics, read: Reader) -> PlaneEstimate:
    """`estimate_plane`'s decision; each cue is measured through `read` (name, measure -> its estimate)."""
    pix = region_pixels(mask)
    edges = edge_families(image, mask, pix, intrinsics)  # the edges and the courses cues share the search
    lines = read("lines", partial(lines_estimate, image, mask, pix, intrinsics, edges))
    blobs = read("blobs", partial(blobs_estimate, image, mask, pix, intrinsics))
    thirds = third_cues(image, mask, pix, intrinsics, edges, read)  # estimated only when asked
    close = partial(either_helps, mask, pix, intrinsics)
    if lines.trusted and blobs.trusted:
        assert lines.normal is not None and blobs.normal is not None
        apart = _angle_deg(lines.normal, blobs.normal)
        if not _agree(lines, blobs):
            disagreement = f"the straight edges and the texture elements disagree by {apart:.1f} degrees"
            return arbitrated(lines, blobs, disagreement, thirds, close)
        # the edges decide: a camera's blur or tone curve moves every element's outline by about the
        # same pixels, which squeezes the small far elements more, while a blurred straight edge stays straight
        return sharpened(replace(lines, reason=f"{lines.reason}; the other cue agrees within {apart:.1f} degrees"),
                         thirds, close)  # fmt: skip
    for cue, other in ((lines, blobs), (blobs, lines)):
        if cue.trusted:  # the other did not rectify; a plane it measured more sharply than this one still bounds it
            if not _sharper(other, cue):
                return sharpened(cue, thirds, close)
            checked = bounded(cue, [other])
            if checked.trusted and other.head_on:  # the sharper reading, head-on, is the one to go by
                return replace(other, reason=f"{other.reason}; the {CUE_WORDS[str(cue.cue)]} read tilt "
                               f"{cue.tilt_deg:.1f} +- {cue.uncertainty_deg:.1f} degrees, less sharply")  # fmt: skip
            return sharpened(checked, thirds, close) if checked.trusted else checked
    bounds = [lines, blobs]
    # one strong family of lines and the spacing of its courses: steep bricks, whose head joints are too short
    courses = read("courses", lambda: bounded(course_estimate(image, mask, pix, intrinsics, edges), bounds))
    if courses.trusted:  # loose courses (a weave's threads lined up as courses) ask the rhythm
        others = third_cues(image, mask, pix, intrinsics, edges, read, bounds)
        return sharpened(courses, tuple(third for third in others if third.cue != courses.cue), close)
    # one periodic rhythm whose frequency is alike on the plane: weaves, whose threads are too fine for edges
    frequency = read("frequency", lambda: bounded(frequency_estimate(image, mask, pix, intrinsics), bounds))
    if frequency.trusted:
        return frequency
    # the texture gradient only as the last resort: it is the least precise cue, so it must not overrule (or be
    # asked to confirm) the others; it is what is left for chips, fibres and stone
    texture = read("texture", lambda: bounded(texture_estimate(image, mask, pix, intrinsics), bounds))
    if texture.trusted:
        return texture
    # none: the one that got further tells the user more
    return lines if lines.normal is not None or blobs.normal is None else blobs


def _measured(estimate: PlaneEstimate) -> bool:
    """Whether a cue passed its own checks and measured a plane with a bootstrap spread, whether or not that plane
    was precise enough to rectify by (a head-on region, or one the estimate is too uncertain to help)."""
    return (
        estimate.normal is not None and estimate.uncertainty_deg is not None and math.isfinite(estimate.uncertainty_deg)
    )


def _sharper(a: PlaneEstimate, b: PlaneEstimate) -> bool:
    """Whether `a` measured a plane (`_measured`) with a smaller bootstrap spread than `b`'s: a looser plane does
    not overrule a sharper one (a dot grid's edges at 8.5 +- 6.8 degrees against its elements' right 17.7 +- 0.1)."""
    return _measured(a) and (b.uncertainty_deg is None or float(a.uncertainty_deg or 0.0) < b.uncertainty_deg)


CUE_WORDS = {"lines": "straight edges", "blobs": "texture elements", "frequency": "rhythm"}


def bounded(estimate: PlaneEstimate, bounds: list[PlaneEstimate]) -> PlaneEstimate:
    """A trusted `estimate`, kept only where it agrees with every other cue (`bounds`: the edges' or the
    elements', or both) that measured a plane more sharply but did not rectify by it (`_sharper`): such a plane is
    not precise enough to rectify by, or the region is seen head-on, but it still says where the plane is not. A
    photo's tone curve alone moved head-on planks from the edges' 0.1 degrees (head-on) to 1.4 +- 1.0 (too
    uncertain), and the courses then read 57 degrees; a head-on dot grid's elements read it head-on while the dots'
    short edges read 35 +- 9.4 degrees. A looser plane does not bound: a weave's edges at 29.2 +- 16.4 declined its
    right rhythm (+- 0.2), 19.3 degrees apart, and let the texture gradient, looser still, decide 16.9 degrees off
    (docs/RECTIFY.md, "Through a camera")."""
    if not estimate.trusted or estimate.normal is None:
        return estimate
    for earlier in bounds:
        if _sharper(earlier, estimate) and not _agree(estimate, earlier):
            assert earlier.normal is not None and earlier.cue is not None
            return replace(
                estimate,
                trusted=False,
                reason=f"{estimate.reason}, but the {CUE_WORDS.get(earlier.cue, earlier.cue)} measured tilt "
                f"{earlier.tilt_deg:.1f} +- {earlier.uncertainty_deg:.1f} degrees, "
                f"{_angle_deg(estimate.normal, earlier.normal):.1f} degrees apart",
            )
    return estimate


def _agree(a: PlaneEstimate, b: PlaneEstimate) -> bool:
    """Whether two estimates with normals agree: within AGREEMENT_DEG plus both uncertainties."""
    assert a.normal is not None and b.normal is not None
    allowed = AGREEMENT_DEG + (a.uncertainty_deg or 0.0) + (b.uncertainty_deg or 0.0)
    return _angle_deg(a.normal, b.normal) <= allowed


@dataclass(frozen=True)
class ThirdCue:
    """A cue asked to arbitrate or sharpen: its name in reasons, its estimate on demand, and whether a trusted
    reading sharper than a loose estimate replaces it even where the two disagree (the rhythm: its spread, over
    hundreds of windows, holds; the courses' stated spread can undercut their error)."""

    cue: str  # as PlaneEstimate.cue: "frequency" or "courses"
    measure: Callable[[], PlaneEstimate]
    overrules_when_sharper: bool

    @property
    def name(self) -> str:
        """The cue in reasons ("the rhythm side with the edges")."""
        return CUE_WORDS.get(self.cue, self.cue)


ThirdCues = tuple[ThirdCue, ...]


def third_cues(
    image: np.ndarray,
    mask: np.ndarray,
    pix: np.ndarray,
    intrinsics: Intrinsics,
    edges: EdgeFamilies,
    read: Reader,
    bounds: list[PlaneEstimate] | None = None,
) -> ThirdCues:
    """The cues asked to arbitrate or sharpen, in order, each measured on demand through `read`: the rhythm, then
    the courses (from the shared edge search); with `bounds`, each reading is kept only where it agrees with them
    (`bounded`), as a later cue's is."""

    def measure(cue: str, estimate: Callable[[], PlaneEstimate]) -> Callable[[], PlaneEstimate]:
        return partial(read, cue, estimate if bounds is None else lambda: bounded(estimate(), bounds))

    rhythm = measure("frequency", partial(frequency_estimate, image, mask, pix, intrinsics, reread=False))
    courses = measure("courses", partial(course_estimate, image, mask, pix, intrinsics, edges))
    return ThirdCue("frequency", rhythm, True), ThirdCue("courses", courses, False)


def arbitrated(
    lines: PlaneEstimate,
    blobs: PlaneEstimate,
    disagreement: str,
    thirds: ThirdCues,
    close: Callable[[PlaneEstimate, PlaneEstimate], bool],
) -> PlaneEstimate:
    """Two trusted cues that disagree: the one a third trusted cue (`thirds`: the rhythm, else the courses) agrees
    with, and it alone; when none or both do, the edges where the two are `close` (`either_helps`), else neither
    (`disagreement` says why)."""
    for third_cue in thirds:
        third = third_cue.measure()
        if not third.trusted or third.normal is None:
            continue
        sides = [cue for cue in (lines, blobs) if _agree(cue, third)]
        if len(sides) == 1:
            side = "edges" if sides[0] is lines else "texture elements"
            verdict = f"{disagreement}, and the {third_cue.name} side with the {side}"
            return replace(sides[0], reason=f"{sides[0].reason}; {verdict}")
    if close(lines, blobs):  # the edges, as where the two agree (`_decided`)
        verdict = f"{disagreement}, but rectifying by either leaves under half the residual if the other is right"
        return replace(lines, reason=f"{lines.reason}; {verdict}")
    return replace(lines, trusted=False, reason=disagreement)


def either_helps(mask: np.ndarray, pix: np.ndarray, intrinsics: Intrinsics, a: PlaneEstimate, b: PlaneEstimate) -> bool:
    """Whether each of two planes, were the other the truth, would leave at most TRUST_RATIO of the residual of
    leaving the region as it is: two cues a degree or two apart (a JPEG's blocks shift the elements' plane by about
    that on tiles) then both rectify well, and the disagreement is no reason to give up (docs/RECTIFY.md, "Through
    a camera")."""
    for truth, used in ((a, b), (b, a)):
        assert truth.normal is not None and used.normal is not None
        grid = region_grid(mask, pix, truth.normal, intrinsics)
        none = predicted_residual(grid, truth.normal, None, intrinsics)
        if not predicted_residual(grid, truth.normal, used.normal, intrinsics) <= TRUST_RATIO * none:
            return False
    return True


def independent(estimate: PlaneEstimate, third: ThirdCue) -> bool:
    """Whether `third` measures the plane apart from `estimate`'s evidence: the courses start from the edges' own
    vanishing point, so with the edges they differ only in the spacing, which wood grain can fake (planks at 45
    degrees through a vignette: edges 45.2 +- 1.8 degrees, right; courses 70.4 +- 1.3)."""
    return not (third.cue == "courses" and estimate.cue == "lines")


def sharpened(
    estimate: PlaneEstimate, thirds: ThirdCues, close: Callable[[PlaneEstimate, PlaneEstimate], bool]
) -> PlaneEstimate:
    """A trusted edges, blobs or courses `estimate`, or a more precise one from the rhythm or the courses (`thirds`,
    never the estimate's own cue) when it is less certain than SHARPEN_ABOVE_DEG: one that is trusted, agrees with
    it (within AGREEMENT_DEG plus both uncertainties) and predicts a smaller residual. Weaves and tiles seen steeply
    give the rhythm a sharper measure than their short or fine edges give the vanishing points, steep bricks the
    courses; at shallow tilts the courses' stated uncertainty undercuts the edges' while their error does not, which
    costs some bricks there but keeps them within 0.05 (docs/RECTIFY.md, "Sharpening a loose estimate"). A trusted
    third cue that `overrules_when_sharper` (the rhythm) and is sharper than the estimate replaces it even where the
    two disagree (a weave's edges 4 to 15 degrees off, or its threads lined up as courses 27 off, its rhythm within
    0.3); the courses must agree. A trusted third cue that disagrees without replacing it, and measured the plane
    `independent`ly, leaves the estimate in doubt, as two disagreeing cues are in `arbitrated`: it is not trusted
    unless the two are `close` (`either_helps`) (a facade's 43 elements read 42.5 +- 4.9 degrees, its courses
    10.9 +- 4.6, the truth 12.1; docs/RECTIFY.md, "A third cue's doubt")."""
    if (estimate.uncertainty_deg or 0.0) <= SHARPEN_ABOVE_DEG or estimate.normal is None:
        return estimate
    for cue in thirds:
        other = cue.measure()
        if not other.trusted or other.normal is None:
            continue
        apart = _angle_deg(other.normal, estimate.normal)
        if _agree(other, estimate):
            if (other.predicted_residual or 0.0) < (estimate.predicted_residual or 0.0):
                reason = f"{other.reason}; the {estimate.cue} cue agrees within {apart:.1f} degrees"
                return replace(other, reason=reason)
            continue
        if cue.overrules_when_sharper and _sharper(other, estimate):
            return replace(other, reason=f"{other.reason}; the {estimate.cue} cue, less sharp, is {apart:.1f} "
                           f"degrees from it")  # fmt: skip
        if independent(estimate, cue) and not close(estimate, other):
            return replace(
                estimate,
                trusted=False,
                reason=f"{estimate.reason}, but the {cue.name} measured tilt {other.tilt_deg:.1f} +- "
                f"{other.uncertainty_deg:.1f} degrees, {apart:.1f} degrees apart",
            )
    return estimate


# ---------------------------------------------------------------------------------------------------------------
# Texture elements: blobs whose shapes are alike on the plane


def grey_copy(image: np.ndarray, mask: np.ndarray, edge: int) -> tuple[np.ndarray, np.ndarray, float]:
    """The photo in grey (float32) and its region, shrunk so the longest edge is at most `edge` (never enlarged),
    and the scale applied. image: HxWx3 uint8; mask: HxW bool."""
    h, w = mask.shape
    scale = min(1.0, edge / max(h, w))
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32)
    if scale >= 1.0:
        return gray, mask, scale
    dims = (max(1, round(w * scale)), max(1, round(h * scale)))
    small = cv2.resize(gray, dims, interpolation=cv2.INTER_AREA).astype(np.float32)
    return small, cv2.resize(mask.astype(np.uint8), dims, interpolation=cv2.INTER_AREA) > 0, scale


# the 3x3 mask that cancels every plane and quadratic of grey levels, leaving white noise times 6 (Immerkaer 1996)
NOISE_MASK = np.array([[1.0, -2.0, 1.0], [-2.0, 4.0, -2.0], [1.0, -2.0, 1.0]])


def noise_level(gray: np.ndarray, inside: np.ndarray) -> float:
    """The photo's noise, in grey levels (standard deviation), over the pixels `inside` (HxW bool) of the HxW grey
    copy: the median absolute response to NOISE_MASK, as a Gaussian's standard deviation. The median keeps the
    texture's edges, which respond too, from counting unless they cover half the region."""
    if not inside.any():
        return 0.0
    response = cv2.filter2D(gray.astype(np.float64), -1, NOISE_MASK)
    return float(np.median(np.abs(response[inside])) / 0.6745 / 6.0)


def region_blobs(image: np.ndarray, mask: np.ndarray) -> Blobs:
    """Light and dark blobs (the photo against its local mean) wholly inside the region, on a BLOB_EDGE copy:
    centroids and second moments, in full-image pixels. image: HxWx3 uint8; mask: HxW bool."""
    gray, small_mask, scale = grey_copy(image, mask, BLOB_EDGE)
    ys, xs = np.nonzero(small_mask)
    extent = int(max(xs.max() - xs.min(), ys.max() - ys.min(), 8))
    window = max(3, extent // 8) | 1
    local = cv2.blur(gray, (window, window))
    eroded = cv2.erode(small_mask.astype(np.uint8), np.ones((5, 5), np.uint8), borderValue=0) > 0
    inside = eroded.ravel()
    contrast = max(BLOB_CONTRAST, BLOB_NOISE_MULTIPLE * noise_level(gray, eroded))
    yy, xx = np.mgrid[0 : gray.shape[0], 0 : gray.shape[1]]
    xr, yr = xx.ravel().astype(np.float64), yy.ravel().astype(np.float64)
    region_area = float(small_mask.sum())
    parts = []
    for polarity in (1.0, -1.0):
        binary = (((gray - local) * polarity) > contrast).astype(np.uint8)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
        lab = labels.ravel()
        area = stats[:, cv2.CC_STAT_AREA].astype(np.float64)
        safe = np.maximum(area, 1.0)
        mx, my = np.bincount(lab, xr, n) / safe, np.bincount(lab, yr, n) / safe
        # pixel-square variance 1/12 added: a blob of one pixel still has a shape
        cxx = np.bincount(lab, xr * xr, n) / safe - mx**2 + 1 / 12
        cyy = np.bincount(lab, yr * yr, n) / safe - my**2 + 1 / 12
        cxy = np.bincount(lab, xr * yr, n) / safe - mx * my
        cut = np.bincount(lab, (~inside).astype(np.float64), n) > 0  # touches the region's edge: shape cut off
        keep = (area >= MIN_BLOB_AREA) & (area < MAX_BLOB_SHARE * region_area) & ~cut
        keep[0] = False
        idx = np.flatnonzero(keep)
        cov = np.stack([cxx[idx], cxy[idx], cxy[idx], cyy[idx]], axis=1).reshape(-1, 2, 2)
        parts.append((mx[idx], my[idx], cov))
    u = (np.concatenate([p[0] for p in parts]) + 0.5) / scale - 0.5
    v = (np.concatenate([p[1] for p in parts]) + 0.5) / scale - 0.5
    return Blobs(u=u, v=v, cov=np.concatenate([p[2] for p in parts]) / scale**2)


def _rays(intrinsics: Intrinsics, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Nx3: the camera rays (x, y, 1) through the pixels (u, v)."""
    return np.stack([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, np.ones_like(u)], axis=1)


def _cross_many(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Kx3: the row-wise a x b (np.cross costs tens of microseconds of set-up a call; the fits call this
    thousands of times)."""
    return np.stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ],
        axis=1,
    )


def _plane_axes_many(normals: np.ndarray) -> np.ndarray:
    """Kx2x3: `plane_axes` of each of the K unit normals (Kx3) at once."""
    x_axis = np.array([1.0, 0.0, 0.0]) - normals[:, :1] * normals
    x_len = np.sqrt((x_axis**2).sum(axis=1, keepdims=True))
    edge_on = x_len < 0.1  # seen edge-on along X: from the camera's Y instead
    if edge_on.any():
        y_axis = np.array([0.0, 1.0, 0.0]) - normals[:, 1:2] * normals
        y_axis /= np.sqrt((y_axis**2).sum(axis=1, keepdims=True))
        x_axis = np.where(edge_on, _cross_many(y_axis, normals), x_axis)
        x_len = np.sqrt((x_axis**2).sum(axis=1, keepdims=True))
    x_axis = x_axis / x_len
    return np.stack([x_axis, _cross_many(normals, x_axis)], axis=1)


def plane_depths(normals: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """KxN: n . r for each of K normals (Kx3) and N rays (Nx3): the inverse depth of the plane n . P = 1 along
    each ray, up to scale (at most 0: the plane is behind the camera there)."""
    return normals @ rays.T


def plane_jacobians(normals: np.ndarray, intrinsics: Intrinsics, rays: np.ndarray) -> np.ndarray:
    """KxNx2x2: d(plane a, b) / d(u, v) at the pixels of `rays` (Nx3, `_rays`), for each plane n . P = 1 (normals
    Kx3) along `plane_axes`. Every plane must be in front of every ray (`plane_depths` > 0)."""
    axes = _plane_axes_many(normals)  # Kx2x3
    w = plane_depths(normals, rays)  # KxN
    num = np.einsum("kij,nj->kni", axes, rays)  # KxNx2: the plane coordinates times w
    focal = np.array([intrinsics.fx, intrinsics.fy])
    # d(num / w) / d(u, v), with d r / d(u, v) = e_x / fx, e_y / fy
    jac = (axes[:, None, :, :2] / focal) * w[:, :, None, None] - num[..., None] * (normals[:, None, None, :2] / focal)
    return jac / (w**2)[..., None, None]


def congruence2(g: np.ndarray, c: np.ndarray) -> np.ndarray:
    """...x3 (a, b, d) of the symmetric G C G^T for ...x2x2 G and symmetric C (broadcast), written out (einsum is
    slow here)."""
    g11, g12, g21, g22 = g[..., 0, 0], g[..., 0, 1], g[..., 1, 0], g[..., 1, 1]
    c11, c12, c22 = c[..., 0, 0], c[..., 0, 1], c[..., 1, 1]
    r11, r12 = g11 * c11 + g12 * c12, g11 * c12 + g12 * c22  # first row of G C
    r21, r22 = g21 * c11 + g22 * c12, g21 * c12 + g22 * c22
    return np.stack([r11 * g11 + r12 * g12, r11 * g21 + r12 * g22, r21 * g21 + r22 * g22], axis=-1)


def log_spd2(m: np.ndarray) -> np.ndarray:
    """...x3 (a, b, d) symmetric positive 2x2 -> ...x3 (l11, sqrt2 l12, l22) of the matrix logarithm, in closed
    form: log M = log(l2) I + (log l1 - log l2) / (l1 - l2) (M - l2 I), the eigenvalues l1 >= l2 from trace and det."""
    a, b, d = m[..., 0], m[..., 1], m[..., 2]
    half_trace = (a + d) / 2
    radius = np.sqrt(((a - d) / 2) ** 2 + b**2)
    l1 = half_trace + radius
    l2 = np.maximum(half_trace - radius, 1e-300)
    log1, log2 = np.log(l1), np.log(l2)
    gap = l1 - l2
    close = gap <= 1e-9 * l1
    slope = np.where(close, 1.0 / l1, (log1 - log2) / np.where(close, 1.0, gap))  # the limit 1 / l when l1 = l2
    return np.stack(
        [log2 + slope * (a - l2), math.sqrt(2.0) * slope * b, log2 + slope * (d - l2)],
        axis=-1,
    )


def _trim_level(d2: np.ndarray, share: float) -> np.ndarray:
    """KxN -> Kx1: the value in each row at or below which `share` of it lies: the lower order statistic of
    np.quantile's position, so `d2 <= level` keeps the same values as `d2 <= np.quantile(d2, share)` (ties aside)
    at a partition's cost."""
    k = math.floor(share * (d2.shape[1] - 1))
    return np.partition(d2, k, axis=1)[:, k : k + 1]


def _in_front(normals: np.ndarray, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K bool: the plane is in front of every ray, Kx3: the normals with those behind replaced by the optical
    axis, so that the costs can be computed for all and set to inf where they are behind)."""
    front = np.all(plane_depths(normals, rays) > 1e-6, axis=1)
    return front, np.where(front[:, None], normals, np.array([0.0, 0.0, 1.0]))


def moments_on_planes(
    u: np.ndarray, v: np.ndarray, cov: np.ndarray, normals: np.ndarray, intrinsics: Intrinsics
) -> tuple[np.ndarray, np.ndarray]:
    """(K bool: the plane is in front of every point, KxNx3: the image second moments `cov` (Nx2x2, at pixels u, v)
    carried onto each plane of normals Kx3, G C G^T as (xx, xy, yy)): the blobs' and the texture lobes' shapes on a
    candidate plane."""
    rays = _rays(intrinsics, u, v)
    front, normals = _in_front(normals, rays)
    return front, congruence2(plane_jacobians(normals, intrinsics, rays), cov)


def log_anisotropy(logs: np.ndarray) -> np.ndarray:
    """...x3 logs of 2x2 SPD matrices (`log_spd2`) -> ...: the squared norm of the trace-free part, 0 when round."""
    return (logs[..., 0] - logs[..., 2]) ** 2 / 2 + logs[..., 1] ** 2


def blob_spreads(blobs: Blobs, normals: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """K: how unlike the blobs' shapes are on each plane (normals Kx3): the trimmed mean squared log-Euclidean
    distance of their plane second moments G C G^T to the centre (inf where the plane is behind a blob)."""
    front, moments = moments_on_planes(blobs.u, blobs.v, blobs.cov, normals, intrinsics)
    logs = log_spd2(moments)  # KxNx3
    d2 = np.sum((logs - np.median(logs, axis=1, keepdims=True)) ** 2, axis=2)
    keep = d2 <= _trim_level(d2, BLOB_TRIM)  # odd blobs (two merged, a speck) must not decide
    count = keep.sum(axis=1, keepdims=True)
    centre = (logs * keep[..., None]).sum(axis=1) / count
    spread = (np.sum((logs - centre[:, None]) ** 2, axis=2) * keep).sum(axis=1) / count[:, 0]
    return np.where(front, spread, math.inf)


def blob_spread(blobs: Blobs, normal: np.ndarray, intrinsics: Intrinsics) -> float:
    """`blob_spreads` of one normal (3)."""
    return float(blob_spreads(blobs, normal[None], intrinsics)[0])


def _normal_of(pq: np.ndarray) -> np.ndarray:
    n = np.array([pq[0], pq[1], 1.0])
    return n / np.linalg.norm(n)


def fit_blob_plane(blobs: Blobs, intrinsics: Intrinsics, start: np.ndarray | None) -> np.ndarray:
    """The normal that makes the blobs most alike: a coarse scan of tilt and direction (unless `start`), then
    Nelder-Mead on (p, q), n ~ (p, q, 1)."""
    return fit_normal(partial(blob_spreads, blobs, intrinsics=intrinsics), start)


def _scan_normals() -> np.ndarray:
    """Kx3: the coarse scan's normals: head-on, then tilts every 5 degrees to 80, BLOB_AZIMUTHS directions each."""
    pqs = [np.zeros(2)]
    for tilt in np.arange(5.0, 80.1, 5.0):
        for k in range(BLOB_AZIMUTHS):
            az = 2 * math.pi * k / BLOB_AZIMUTHS
            pqs.append(math.tan(math.radians(tilt)) * np.array([math.cos(az), math.sin(az)]))
    return np.stack([_normal_of(pq) for pq in pqs])


SCAN_NORMALS = _scan_normals()


def fit_normal(
    spreads: Callable[[np.ndarray], np.ndarray],
    start: np.ndarray | None,
    xatol: float = 1e-5,
    scan: np.ndarray | None = None,
) -> np.ndarray:
    """3: the unit normal minimising `spreads` (Kx3 unit normals -> K costs): a coarse scan of tilt and direction
    (unless `start`; all of SCAN_NORMALS costed in one call, or their costs given as `scan`), its BLOB_STARTS best
    cells refined by Nelder-Mead on (p, q), n ~ (p, q, 1), to `xatol` in p and q."""

    def cost(pq: np.ndarray) -> float:
        return float(spreads(_normal_of(pq)[None])[0])

    if start is not None:
        starts = [start[:2] / start[2]]
    else:  # the scan's few best cells, each refined: the cost has local minima at steep tilts
        costs = spreads(SCAN_NORMALS) if scan is None else scan
        order = np.argsort(costs, kind="stable")[:BLOB_STARTS]
        starts = [SCAN_NORMALS[i, :2] / SCAN_NORMALS[i, 2] for i in order]

    def refined(pq: np.ndarray) -> Any:
        step = SIMPLEX_STEP * (1.0 + float(np.hypot(pq[0], pq[1])))
        simplex = pq + np.array([[0.0, 0.0], [step, 0.0], [0.0, step]])
        options = {"xatol": xatol, "fatol": 1e-10, "maxiter": 300, "initial_simplex": simplex}
        return minimize(cost, pq, method="Nelder-Mead", options=options)

    res = min((refined(pq) for pq in starts), key=lambda r: r.fun)
    return _normal_of(res.x)


def blobs_estimate(image: np.ndarray, mask: np.ndarray, pix: np.ndarray, intrinsics: Intrinsics) -> PlaneEstimate:
    """The plane that makes the region's texture elements (blobs) alike in shape and size, judged."""
    blobs = region_blobs(image, mask)
    if len(blobs.u) > MAX_BLOBS:
        keep = np.linspace(0, len(blobs.u) - 1, MAX_BLOBS).astype(int)
        blobs = Blobs(blobs.u[keep], blobs.v[keep], blobs.cov[keep])
    count = len(blobs.u)
    if count < MIN_BLOBS:
        return PlaneEstimate(False, f"too few texture elements ({count} blobs)", cue="blobs")
    scan = blob_spreads(blobs, SCAN_NORMALS, intrinsics)
    if scan.min() > BLOB_SCAN_UNALIKE:  # far from alike on every plane: refining cannot reach BLOB_ALIKE
        normal = SCAN_NORMALS[int(np.argmin(scan))]
        tilt = tilt_of(normal)
        reason = f"the texture elements are not alike enough to measure the plane ({scan.min():.3f})"
        return PlaneEstimate(False, reason, normal=normal, tilt_deg=tilt, cue="blobs", blobs=count)
    normal = fit_normal(partial(blob_spreads, blobs, intrinsics=intrinsics), None, scan=scan)
    tilt = tilt_of(normal)
    base = PlaneEstimate(False, "", normal=normal, tilt_deg=tilt, cue="blobs", blobs=count)
    alike = blob_spread(blobs, normal, intrinsics)
    if alike > BLOB_ALIKE:  # random elements (chips, fibres): their bootstrap misses the bias, measured in RECTIFY.md
        return replace(base, reason=f"the texture elements are not alike enough to measure the plane ({alike:.3f})")
    if not line_outside_region(normal, pix, intrinsics):
        return replace(base, reason="the estimated horizon crosses or grazes the region")
    rng = np.random.default_rng(SEED)
    boot = []
    for _ in range(BLOB_BOOTSTRAP):
        pick = rng.choice(count, count)
        sample = Blobs(blobs.u[pick], blobs.v[pick], blobs.cov[pick])
        boot.append(fit_blob_plane(sample, intrinsics, normal))
    return _judged(base, boot, mask, pix, intrinsics, f"{count} texture elements")


# ---------------------------------------------------------------------------------------------------------------
# One family of lines and the spacing of its courses


@dataclass(frozen=True)
class CourseProfile:
    """The region's grey levels averaged along the lines through one vanishing point: a 1-D profile across them.

    Each region pixel lies on one line through the point; that line meets a fixed transversal (through the
    region's centre, square to the direction of the point) at t. Lines parallel on the plane and equally spaced
    there (courses of bricks) are equally spaced in s = t / (1 + c t) for one c: the 1-D perspective left once the
    point is known. Averaging along the lines keeps the courses and washes out the staggered head joints."""

    t: np.ndarray  # B bin centres, scaled to [-1, 1] over the region
    bins: np.ndarray  # N each pixel's bin
    gray: np.ndarray  # N each pixel's grey level
    along: np.ndarray  # N each pixel's position along the lines (pixels), for the bootstrap's chunks
    centre: np.ndarray  # 2 the transversal's point (pixels)
    across: np.ndarray  # 2 the transversal's unit direction
    half: float  # pixels: t = 1 here


@dataclass(frozen=True)
class CoursePixels:
    """The region's pixels the course profiles bin (an even subsample of at most COURSE_PIXELS, away from its
    edge) and their grey levels: the same for every vanishing point tried, so taken from the photo once."""

    points: np.ndarray  # Nx2 pixel positions (x, y)
    gray: np.ndarray  # N grey levels


def course_pixels(image: np.ndarray, mask: np.ndarray) -> CoursePixels | None:
    """The pixels of `mask` (HxW bool) 2 px or more inside it, evenly subsampled to COURSE_PIXELS, with their grey
    levels in `image` (HxWx3 uint8); None when the region is too thin (fewer than 100)."""
    inside = cv2.erode(mask.astype(np.uint8), np.ones((5, 5), np.uint8), borderValue=0) > 0
    ys, xs = np.nonzero(inside)
    if len(xs) < 100:
        return None
    pick = np.linspace(0, len(xs) - 1, min(len(xs), COURSE_PIXELS)).astype(int)
    ys, xs = ys[pick], xs[pick]
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)[ys, xs].astype(np.float64)
    return CoursePixels(np.stack([xs, ys], axis=1).astype(np.float64), gray)


def course_profile(pixels: CoursePixels, vp: np.ndarray) -> CourseProfile:
    """Bin the region's `pixels` (`course_pixels`) by the line through `vp` (3, homogeneous pixels) they lie on."""
    pts = pixels.points
    centre = pts.mean(axis=0)
    t, across = transversal_positions(pts, centre, vp[None, :])
    bins, counts = course_bins(t)
    count = int(counts[0, 0])
    toward = np.array([across[0, 1], -across[0, 0]])
    centres = (np.arange(count) + 0.5) / count * 2 - 1
    return CourseProfile(
        centres, bins[0], pixels.gray, (pts - centre) @ toward, centre, across[0], float(np.abs(t).max())
    )


def transversal_positions(points: np.ndarray, centre: np.ndarray, vps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(MxN t, Mx2 across): where the line through each of N `points` (Nx2 pixels) and each of M points `vps` (Mx3,
    homogeneous) meets the transversal through `centre` (2, the points' mean) square to the direction of that point
    (pixels from the centre, along `across`, the transversal's unit direction)."""
    toward = vps[:, :2] - centre[None, :] * vps[:, 2:3]
    toward = toward / np.linalg.norm(toward, axis=1, keepdims=True)
    across = np.stack([-toward[:, 1], toward[:, 0]], axis=1)
    x, y = points[:, 0][None, :], points[:, 1][None, :]
    # the line through a point and vp, (a, b, c) = (x, y, 1) x vp; where it meets centre + t across
    a = y * vps[:, 2:3] - vps[:, 1:2]
    b = vps[:, 0:1] - x * vps[:, 2:3]
    c = x * vps[:, 1:2] - y * vps[:, 0:1]
    t = -(a * centre[0] + b * centre[1] + c) / (a * across[:, 0:1] + b * across[:, 1:2])
    return t, across


def course_bins(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(MxN bins, Mx1 count): each row of transversal positions `t` (MxN) in `count` even bins over its extent,
    about two a pixel across the courses, at most COURSE_BINS."""
    half = np.abs(t).max(axis=1, keepdims=True)
    count = np.minimum(COURSE_BINS, np.maximum(16, 2 * half)).astype(int)
    return np.clip(((t / half + 1) / 2 * count).astype(int), 0, count - 1), count


def _transversal_t(lines: np.ndarray, centre: np.ndarray, across: np.ndarray) -> np.ndarray:
    """N: where each homogeneous line (Nx3) meets the transversal through `centre` along `across` (pixels from the
    centre)."""
    transversal = np.cross(np.r_[centre, 1.0], np.r_[centre + across, 1.0])
    meet = np.cross(lines, transversal[None, :])
    return (meet[:, :2] / meet[:, 2:3] - centre) @ across


def profile_of(course: CourseProfile, keep: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(t K, profile K): the mean grey level of each bin (of the pixels in `keep`, a resample, or all), bins of
    fewer than three pixels dropped; the slow trend (a quadratic) removed and the ends tapered, so only the
    courses' rhythm is left."""
    bins = course.bins if keep is None else course.bins[keep]
    gray = course.gray if keep is None else course.gray[keep]
    count = np.bincount(bins, minlength=len(course.t))
    total = np.bincount(bins, gray, minlength=len(course.t))
    ok = count >= 3
    t, profile = course.t[ok], total[ok] / np.maximum(count[ok], 1)
    if len(t) < 16:
        return t, np.zeros(len(t))
    profile = profile - np.polyval(np.polyfit(t, profile, 2), t)
    return t, profile * np.hanning(len(t) + 2)[1:-1]


def _powers(row: np.ndarray, count: int) -> np.ndarray:
    """count x N: row ** 0, row ** 1, ..., row ** (count - 1), elementwise."""
    return np.cumprod(np.vstack([np.ones_like(row), np.broadcast_to(row, (count - 1, len(row)))]), axis=0)


def _dft_power(s: np.ndarray, profile: np.ndarray, k: np.ndarray) -> np.ndarray:
    """K: |sum profile exp(-2 pi i k s)|^2 at the evenly spaced frequencies `k` (cycles across s in [0, 1]). The
    frequencies are split into about sqrt(K) blocks of as many: each exponential is one of the first block's times
    one block's offset, so the sums are one small complex matrix product, and the few exponentials left come from
    three by powers (several times cheaper than K x N exponentials, or a recurrence along all of k)."""
    n = len(k)
    step = float(k[1] - k[0]) if n > 1 else 0.0
    width = max(1, math.isqrt(n))
    first = _powers(np.exp(-2j * np.pi * step * s), width) * (np.exp(-2j * np.pi * k[0] * s) * profile)
    offsets = _powers(np.exp(-2j * np.pi * step * width * s), -(-n // width))
    return np.abs((offsets @ first.T).reshape(-1)[:n]) ** 2


def _even_s(t: np.ndarray, c: float, at: np.ndarray | None = None) -> np.ndarray:
    """s = t / (1 + c t) of the bins `t`, or of other places `at` on the same transversal, scaled so that the bins
    span [0, 1]."""
    s = t / (1 + c * t)
    lo, span = float(s.min()), max(float(s.max() - s.min()), 1e-12)
    return ((s if at is None else at / (1 + c * at)) - lo) / span


def rhythm(t: np.ndarray, profile: np.ndarray, c: float, step: float) -> float:
    """How much of the profile one frequency holds when the bins sit at s = t / (1 + c t): the largest |DFT|^2
    (frequencies every `step` cycles across the region, from 4 to a period of 6 bins), over the profile's power.
    A non-uniform DFT over the bins as they are, each weighted alike: resampling s uniformly would weigh the
    stretched (near) side by its stretch, and a few smooth pixels there would look like a rhythm."""
    k = np.arange(4.0, max(len(t) / 6.0, 5.0), step)
    power = _dft_power(_even_s(t, c), profile, k)
    return float(power.max()) / max(float(profile @ profile) * len(t), 1e-12)


def dominant_frequency(t: np.ndarray, profile: np.ndarray, c: float) -> tuple[float, float]:
    """(cycles across s in [0, 1], its |DFT|^2): the profile's strongest frequency at the plane `c`, on the grid
    `rhythm` searches."""
    k = np.arange(4.0, max(len(t) / 6.0, 5.0), 0.25)
    power = _dft_power(_even_s(t, c), profile, k)
    best = int(np.argmax(power))
    return float(k[best]), float(power[best])


def harmonic_share(t: np.ndarray, profile: np.ndarray, c: float, dominant: tuple[float, float]) -> float:
    """The power at twice the dominant frequency (`dominant_frequency` at the plane `c`) over the dominant's:
    courses are sharp joints repeated (bricks' mortar: strong harmonics); wood grain is near sinusoidal and not
    periodic on the plane, so its best rhythm has almost none (measured in docs/RECTIFY.md)."""
    top, power = dominant
    second = _dft_power(_even_s(t, c), profile, np.arange(2 * top - 0.5, 2 * top + 0.51, 0.25))
    return float(second.max()) / max(power, 1e-12)


def lattice_concentration(course: CourseProfile, lines: Segments, t: np.ndarray, c: float, top: float) -> float:
    """How closely the family's lines (merged, each weighted by its length) sit on the lattice of the profile's
    dominant frequency `top` (cycles across s, `dominant_frequency`) at the plane `c`: |sum w exp(2 pi i k s)| /
    sum w over the lines crossing the transversal within the region, s each line's place as the bins' s
    (`_even_s`); 1 when every line is on it, about 0 for lines placed at random. The profile can be soft where its
    lines are not (seams between faded patches)."""
    crossing = _transversal_t(lines.lines, course.centre, course.across) / course.half
    inside = np.abs(crossing) <= 1.0
    if not inside.any():
        return 0.0
    s = _even_s(t, c, crossing[inside])
    weight = lines.length[inside]
    return float(abs(np.sum(weight * np.exp(2j * np.pi * top * s))) / weight.sum())


def fit_rhythm(t: np.ndarray, profile: np.ndarray) -> float:
    """c in [-COURSE_C, COURSE_C] (the image scale across the region changing at most ((1 + COURSE_C) /
    (1 - COURSE_C))^2 fold) that makes the courses most evenly spaced: a coarse scan, then a finer one round its
    best."""
    coarse = np.linspace(-COURSE_C, COURSE_C, 46)
    best = float(coarse[int(np.argmax([rhythm(t, profile, float(c), 0.5) for c in coarse]))])
    fine = np.linspace(best - 0.04, best + 0.04, 21)
    return float(fine[int(np.argmax([rhythm(t, profile, float(c), 0.25) for c in fine]))])


def normal_from_course(course: CourseProfile, vp: np.ndarray, c: float, intrinsics: Intrinsics) -> np.ndarray:
    """3: the plane whose vanishing line passes through `vp` and the transversal's point at t = -1 / c (where the
    courses' spacing would shrink to nothing), facing away."""
    if abs(c) < 1e-9:
        point = np.r_[course.across, 0.0]
    else:
        point = np.r_[course.centre + (-course.half / c) * course.across, 1.0]
    normal = intrinsics.K.T @ np.cross(vp, point)
    normal /= np.linalg.norm(normal)
    return normal if normal[2] >= 0 else -normal


def course_estimate(
    image: np.ndarray, mask: np.ndarray, pix: np.ndarray, intrinsics: Intrinsics, edges: EdgeFamilies | None = None
) -> PlaneEstimate:
    """The plane from one strong family of lines (its vanishing point) and the even spacing of those lines on the
    plane (the courses of bricks), judged: for steep views where the other family (head joints, plank ends) is
    too short to give its point. `edges`: the region's edge search, done here when None."""
    edges = edges or edge_families(image, mask, pix, intrinsics)
    segments, found, rng = edges.segments, edges.found, edges.generator()
    h, w = mask.shape
    tol = MERGE_TOL / min(1.0, WORK_EDGE / max(h, w))
    if found is not None:
        families = [(found[0], found[2]), (found[1], found[3])]
    else:  # the second family is too short even to be found: the strongest point alone
        one = find_one_vp(segments, intrinsics, rng, edges.box)
        if one is None:
            return PlaneEstimate(False, "too few straight edges for a vanishing point", cue="courses")
        families = [one]
    lengths = [float(merge_collinear(segments.subset(inl), tol).length.sum()) for _, inl in families]
    vp, inliers = families[int(np.argmax(lengths))]
    family = segments.subset(inliers)
    lines = merge_collinear(family, tol)
    count = len(lines.p)
    if count < COURSE_LINES:
        return PlaneEstimate(False, f"no strong family of straight lines ({count} lines)", cue="courses")
    pixels = edges.pixels
    if pixels is None:
        return PlaneEstimate(False, "the region is too thin to measure its courses", cue="courses")
    course = course_profile(pixels, vp)
    t, profile = profile_of(course)
    c = fit_rhythm(t, profile)
    normal = normal_from_course(course, vp, c, intrinsics)
    tilt = tilt_of(normal)
    along = np.linalg.inv(intrinsics.K) @ vp  # the courses' direction on the plane
    axis = level_axis(normal, (along, np.cross(normal, along)))
    base = PlaneEstimate(False, "", normal=normal, tilt_deg=tilt, segments=(count, 0), cue="courses", axis=axis)
    if abs(c) > COURSE_C - COURSE_EDGE:  # grain or noise, not courses: the best is the most extreme perspective
        return replace(base, reason="the lines' spacing shows no even courses")
    dominant = dominant_frequency(t, profile, c)
    harmonic = harmonic_share(t, profile, c, dominant)
    if harmonic < COURSE_HARMONIC:
        on_lattice = lattice_concentration(course, lines, t, c, dominant[0])
        if on_lattice < COURSE_LATTICE:
            return replace(
                base,
                reason=f"the lines' rhythm is not sharp joints ({harmonic:.2f} second harmonic) and the lines are "
                f"not on it ({on_lattice:.2f})",
            )
    if not line_outside_region(normal, pix, intrinsics):
        return replace(base, reason="the estimated horizon crosses or grazes the region")
    # the bootstrap resamples both measurements: the family's segments (its point) and chunks of the region along
    # the lines (the profile); neighbouring pixels are not independent, chunks of a course's length nearly are
    scale = float(max(w, h))
    chunk_edges = np.quantile(course.along, np.linspace(0, 1, COURSE_CHUNKS + 1)[1:-1])
    chunk = np.searchsorted(chunk_edges, course.along)
    members = [np.flatnonzero(chunk == k) for k in range(COURSE_CHUNKS)]
    boot = []
    for _ in range(COURSE_BOOTSTRAP):
        b_vp = refine_vp(family.subset(rng.choice(len(family.p), len(family.p))), vp, scale)
        b_course = course_profile(pixels, b_vp)
        keep = np.concatenate([members[k] for k in rng.choice(COURSE_CHUNKS, COURSE_CHUNKS)])
        b_t, b_profile = profile_of(b_course, keep)
        boot.append(normal_from_course(b_course, b_vp, fit_rhythm(b_t, b_profile), intrinsics))
    return _judged(base, boot, mask, pix, intrinsics, f"{count} parallel lines and their even spacing")


# ---------------------------------------------------------------------------------------------------------------
# Texture gradient: windows whose autocorrelation is alike on the plane


@dataclass(frozen=True)
class TextureWindows:
    """Square windows of the region and the shape of their texture's autocorrelation peak, in full-image pixels."""

    u: np.ndarray  # N window centre x
    v: np.ndarray  # N window centre y
    cov: np.ndarray  # Nx2x2 second moments of the autocorrelation's central lobe (pixels^2 of lag)

    def subset(self, keep: np.ndarray) -> TextureWindows:
        return TextureWindows(self.u[keep], self.v[keep], self.cov[keep])


def _window_envelope(size: int) -> tuple[np.ndarray, np.ndarray]:
    """(size x size Hann taper, (size + 1) x (size + 1) its own autocorrelation at lags -size/2..size/2, peak 1):
    the taper keeps the window's edges out of the spectrum; dividing by its autocorrelation undoes the taper's
    narrowing of the measured peak (an image-space shape, which would otherwise bias every window alike)."""
    hann = np.hanning(size + 2)[1:-1]
    taper = np.outer(hann, hann)
    return taper, _autocorrelation(taper[None], size)[0]


def _autocorrelation(patches: np.ndarray, size: int) -> np.ndarray:
    """Nxsxs -> Nx(size+1)x(size+1): circular-free autocorrelation (zero padded FFT) at lags -size/2..size/2,
    centred (lag 0 at [size/2, size/2])."""
    spectrum = np.fft.rfft2(patches, s=(2 * size, 2 * size))
    corr = np.fft.irfft2(spectrum.real**2 + spectrum.imag**2, s=(2 * size, 2 * size))
    lags = np.arange(-(size // 2), size // 2 + 1) % (2 * size)  # circular index of each lag: no shift of it all
    return corr[:, lags[:, None], lags[None, :]]


def lobe_moments(rho: np.ndarray) -> np.ndarray | None:
    """2x2: the second moment (lags^2) of the autocorrelation's central lobe, weighted by rho - LOBE_LEVEL over the
    connected part above LOBE_LEVEL that holds lag 0; None when that part reaches the crop's edge (the texture is
    too coarse for the window). rho: (s+1)x(s+1), lag 0 in the centre, rho = 1 there.

    Why this measure: if the plane's texture is T, the photo near a point is T(J x) (J: the local Jacobian
    image -> plane), so its autocorrelation is R_T(J tau) and the lobe's moments are J^-1 C_T J^-T: on the plane,
    J C J^T is the same in every window of a homogeneous texture. The weights fall to 0 at the level, so the
    measure does not jump with the pixel grid; the lobe is a few chips or fibres wide, far above the pixel blur."""
    above = (rho > LOBE_LEVEL).astype(np.uint8)
    _, labels = cv2.connectedComponents(above, connectivity=4)
    c = rho.shape[0] // 2
    lobe = labels == labels[c, c]
    if lobe[0].any() or lobe[-1].any() or lobe[:, 0].any() or lobe[:, -1].any():
        return None
    lag = np.arange(rho.shape[0], dtype=np.float64) - c
    ty, tx = np.meshgrid(lag, lag, indexing="ij")
    w = np.where(lobe, rho - LOBE_LEVEL, 0.0)
    total = w.sum()
    sxx, sxy, syy = (w * tx * tx).sum() / total, (w * tx * ty).sum() / total, (w * ty * ty).sum() / total
    return np.array([[sxx, sxy], [sxy, syy]])


@dataclass(frozen=True)
class WindowCorrelations:
    """Small overlapping windows of the region and their texture's autocorrelation, in work pixels."""

    x: np.ndarray  # N window centre x
    y: np.ndarray  # N window centre y
    corr: np.ndarray  # Nx(s+1)x(s+1) autocorrelation (grey levels^2, taper undone), lag 0 in the centre
    scale: float  # work pixels per full-image pixel


def window_correlations(image: np.ndarray, mask: np.ndarray, size: int = TEXTURE_WINDOW) -> WindowCorrelations:
    """Windows of `size` work pixels every size / 2, wholly inside the region (on a TEXTURE_EDGE copy), with their
    autocorrelations; plain windows (no texture) are dropped. image: HxWx3 uint8; mask: HxW bool."""
    gray, small_mask, scale = grey_copy(image, mask, TEXTURE_EDGE)
    empty = WindowCorrelations(np.zeros(0), np.zeros(0), np.zeros((0, size + 1, size + 1)), scale)
    ys, xs = np.nonzero(small_mask)
    if len(xs) == 0:
        return empty
    # a window wholly inside: its centre is inside the mask eroded by half a window
    inside = cv2.erode(small_mask.astype(np.uint8), np.ones((size + 1, size + 1), np.uint8), borderValue=0) > 0
    half = size // 2
    grid_y, grid_x = np.meshgrid(
        np.arange(ys.min() + half, ys.max() - half + 1, half), np.arange(xs.min() + half, xs.max() - half + 1, half)
    )
    keep = inside[grid_y, grid_x]
    cy, cx = grid_y[keep], grid_x[keep]
    if len(cx) == 0:
        return empty
    patches = np.stack(
        [gray[y - half : y - half + size, x - half : x - half + size] for y, x in zip(cy, cx, strict=True)]
    )
    patches = patches.astype(np.float64)
    patches -= patches.mean(axis=(1, 2), keepdims=True)
    textured = patches.std(axis=(1, 2)) >= MIN_WINDOW_CONTRAST
    taper, envelope = _window_envelope(size)
    corr = _autocorrelation(patches[textured] * taper, size) / envelope
    return WindowCorrelations(cx[textured].astype(np.float64), cy[textured].astype(np.float64), corr, scale)


def pool_blocks(windows: WindowCorrelations, pick: np.ndarray | None = None) -> TextureWindows:
    """The windows (those in `pick`, a resample, or all) pooled into square blocks, TEXTURE_BLOCKS across the
    longer side of the region: each block's lobe is measured on the sum of its windows' autocorrelations (pooling
    the power, not averaging the lobes: one window holds too few chips or fibres for a steady lobe), at the mean of
    their centres. Blocks of fewer than three windows, or whose lobe fills the window, are dropped.
    -> in full-image pixels."""
    idx = np.arange(len(windows.x)) if pick is None else pick
    empty = TextureWindows(np.zeros(0), np.zeros(0), np.zeros((0, 2, 2)))
    if len(windows.x) == 0:
        return empty
    x0, y0 = windows.x.min(), windows.y.min()
    cell = (max(windows.x.max() - x0, windows.y.max() - y0) + 1.0) / TEXTURE_BLOCKS
    key = np.floor((windows.x - x0) / cell).astype(int) * (TEXTURE_BLOCKS + 1) + np.floor(
        (windows.y - y0) / cell
    ).astype(int)
    us, vs, covs = [], [], []
    centre = windows.corr.shape[1] // 2
    for block in np.unique(key[idx]):
        members = idx[key[idx] == block]
        if len(members) < 3:
            continue
        pooled = windows.corr[members].sum(axis=0)
        moments = lobe_moments(pooled / pooled[centre, centre])
        if moments is not None:
            us.append(windows.x[members].mean())
            vs.append(windows.y[members].mean())
            covs.append(moments)
    if not us:
        return empty
    u = (np.array(us) + 0.5) / windows.scale - 0.5
    v = (np.array(vs) + 0.5) / windows.scale - 0.5
    return TextureWindows(u, v, np.array(covs) / windows.scale**2)


def resolved_blocks(blocks: TextureWindows, scale: float) -> TextureWindows:
    """The blocks whose lobe is wider than the pixels' own blur (its minor radius at least MIN_LOBE work pixels;
    `scale`: work pixels per full-image pixel). On a steep plane the far blocks' texture is squeezed below the
    pixels while the near ones still show it."""
    if len(blocks.u) == 0:
        return blocks
    minor = np.sqrt(np.maximum(np.linalg.eigvalsh(blocks.cov)[:, 0], 0.0)) * scale
    return blocks.subset(minor >= MIN_LOBE)


def block_roundness(blocks: TextureWindows, normal: np.ndarray, intrinsics: Intrinsics) -> float:
    """The median over the blocks of each one's lobe anisotropy on the plane `normal` (J C J^T; the squared norm of
    its log's trace-free part, as `texture_shape_costs` measures their mean's). An isotropic texture on its own
    plane is round in every block; a texture whose blocks are elongated in different directions (veins, grain,
    fibres) can have a round mean on a wrong plane, but not round blocks."""
    front, plane = moments_on_planes(blocks.u, blocks.v, blocks.cov, normal[None], intrinsics)  # 1, 1xNx3
    return float(np.median(log_anisotropy(log_spd2(plane)[0]))) if front[0] else math.inf


def texture_shape_costs(
    windows: TextureWindows, normals: np.ndarray, intrinsics: Intrinsics
) -> tuple[np.ndarray, np.ndarray]:
    """(K, K) for planes of normals Kx3, from the windows' lobes on each plane, J C J^T (inf where the plane is
    behind a window):

    - spread: how unlike the lobes are: the mean squared log distance of each to their log-Euclidean mean, after
      whitening by that mean (so a common shape or scale of the texture costs nothing and only the change across
      the region counts), the farthest (1 - TEXTURE_TRIM) left out;
    - anisotropy: how far their mean is from round: the squared norm of the deviator (the trace-free part) of the
      mean log, 0 for an isotropic texture on its own plane, twice the square of the log of its axes' ratio
      otherwise."""
    front, plane = moments_on_planes(windows.u, windows.v, windows.cov, normals, intrinsics)  # K, KxNx3
    mean_log = log_spd2(plane).mean(axis=1)  # Kx3
    off = mean_log[:, 1] / math.sqrt(2.0)
    lm = np.stack([np.stack([mean_log[:, 0], off], axis=1), np.stack([off, mean_log[:, 2]], axis=1)], axis=1)
    values, vectors = np.linalg.eigh(lm)
    whiten = (vectors * np.exp(-values / 2)[:, None, :]) @ vectors.transpose(0, 2, 1)  # the means' inverse roots
    full = np.stack([plane[..., 0], plane[..., 1], plane[..., 1], plane[..., 2]], axis=-1).reshape(
        *plane.shape[:2], 2, 2
    )
    logs = log_spd2(congruence2(whiten[:, None], full))
    d2 = np.sum(logs**2, axis=2)
    keep = d2 <= _trim_level(d2, TEXTURE_TRIM)  # a window on a stain or a seam must not decide
    spread = (d2 * keep).sum(axis=1) / keep.sum(axis=1)
    anisotropy = log_anisotropy(mean_log)
    return np.where(front, spread, math.inf), np.where(front, anisotropy, math.inf)


def texture_spreads(windows: TextureWindows, normals: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """K: how unlike the windows' lobes are on each plane (normals Kx3; `texture_shape_costs`' spread)."""
    return texture_shape_costs(windows, normals, intrinsics)[0]


def isotropic_texture_spreads(windows: TextureWindows, normals: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """K: the lobes' spread plus their mean's anisotropy on each plane (`texture_shape_costs`): alike and round."""
    spread, anisotropy = texture_shape_costs(windows, normals, intrinsics)
    return spread + anisotropy


def window_clusters(windows: WindowCorrelations) -> list[np.ndarray]:
    """The windows grouped by the window-sized cell their centre falls in (about four each): the bootstrap's
    units. Overlapping windows share pixels, so resampling them one by one would count the same texture twice and
    understate the spread; cells of a window's size overlap only at their rims."""
    if len(windows.x) == 0:
        return []
    size = float(windows.corr.shape[1] - 1)
    cell = np.floor(windows.x / size).astype(int) * 100_000 + np.floor(windows.y / size).astype(int)
    return [np.flatnonzero(cell == c) for c in np.unique(cell)]


def texture_estimate(image: np.ndarray, mask: np.ndarray, pix: np.ndarray, intrinsics: Intrinsics) -> PlaneEstimate:
    """The plane that makes the texture's autocorrelation alike across the region (shape from texture), judged; or,
    where the texture is nearly round on that plane, the one that also makes it round, if the two agree and it
    predicts a smaller residual; or, where neither is trusted, an isotropic reading round in every block (module
    docstring). Where the far blocks are too fine for the pixels, the blocks left span less of the region's depth
    than the gradient needs, and only that last reading may decide."""
    windows = window_correlations(image, mask)
    every = pool_blocks(windows)
    if len(every.u) < MIN_BLOCKS:
        return PlaneEstimate(
            False, f"too little texture to compare across the region ({len(every.u)} blocks)", cue="texture"
        )
    blocks = resolved_blocks(every, windows.scale)
    count = len(blocks.u)
    if count < MIN_BLOCKS:  # a lobe near the pixel's own blur has the pixels' shape, not the texture's: no measure
        return PlaneEstimate(
            False,
            f"the texture is too fine for the pixels to show its gradient ({count} of {len(every.u)} blocks resolved)",
            cue="texture",
        )
    resampled = resampled_blocks(windows)
    fits = TextureFits(blocks, resampled, mask, pix, intrinsics)
    if count < len(every.u):
        round_fit = fits.round_in_blocks()
        if round_fit.trusted:
            return round_fit
        return replace(
            round_fit, reason=f"{round_fit.reason} ({count} of {len(every.u)} blocks resolved: the gradient's far "
            "part is too fine)",
        )  # fmt: skip
    alike = fits.alike()
    if alike.trusted:
        return alike
    round_fit = fits.round_in_blocks()
    return round_fit if round_fit.trusted else alike


def resampled_blocks(windows: WindowCorrelations) -> list[TextureWindows]:
    """The bootstrap's samples: the clusters of windows resampled and pooled again (resolved blocks only)."""
    rng = np.random.default_rng(SEED)
    clusters = window_clusters(windows)
    resampled = []
    for _ in range(TEXTURE_BOOTSTRAP):
        drawn = rng.choice(len(clusters), len(clusters))
        sample = resolved_blocks(pool_blocks(windows, np.concatenate([clusters[k] for k in drawn])), windows.scale)
        if len(sample.u) >= MIN_BLOCKS:
            resampled.append(sample)
    return resampled


class TextureFits:
    """The texture cue's fits of one region's blocks, sharing their coarse scan."""

    def __init__(
        self,
        blocks: TextureWindows,
        resampled: list[TextureWindows],
        mask: np.ndarray,
        pix: np.ndarray,
        intrinsics: Intrinsics,
    ) -> None:
        self.blocks, self.resampled, self.mask, self.pix, self.intrinsics = blocks, resampled, mask, pix, intrinsics
        self.scan_spread, self.scan_anisotropy = texture_shape_costs(blocks, SCAN_NORMALS, intrinsics)
        self.evidence = f"{len(blocks.u)} blocks of isotropic texture"

    def _fit(
        self,
        spreads: Callable[..., np.ndarray],
        evidence: str,
        start: np.ndarray | None,
        boot_xatol: float = 1e-5,
        scan: np.ndarray | None = None,
    ) -> PlaneEstimate:
        return _texture_fit(spreads, self.blocks, self.resampled, self.mask, self.pix, self.intrinsics, evidence,
                            start, boot_xatol, scan)  # fmt: skip

    def alike(self) -> PlaneEstimate:
        """The blocks alike on the plane (the texture gradient), judged; where the texture is nearly round on that
        plane (TEXTURE_ISOTROPIC), the fit that also makes it round replaces it if the two agree and it predicts a
        smaller residual."""
        alike = self._fit(texture_spreads, f"{len(self.blocks.u)} blocks of texture gradient", None,
                          scan=self.scan_spread)  # fmt: skip
        assert alike.normal is not None
        if texture_shape_costs(self.blocks, alike.normal[None], self.intrinsics)[1][0] > TEXTURE_ISOTROPIC:
            return alike
        isotropic = self._fit(isotropic_texture_spreads, self.evidence, alike.normal, boot_xatol=TEXTURE_BOOT_XATOL)
        if isotropic.normal is None or alike.uncertainty_deg is None or not _agree(alike, isotropic):
            return alike
        trusted = [e for e in (alike, isotropic) if e.trusted]
        return min(trusted, key=lambda e: e.predicted_residual or 0.0) if trusted else alike

    def round_in_blocks(self) -> PlaneEstimate:
        """The isotropic fit from the coarse scan, judged (its bootstrap) only where the texture is round in its
        median block on that plane (`block_roundness`, BLOCK_ROUND): where no plane makes each block round, the
        texture is not isotropic and the reading says nothing."""
        costs = partial(isotropic_texture_spreads, self.blocks, intrinsics=self.intrinsics)
        normal = fit_normal(costs, None, TEXTURE_BOOT_XATOL, scan=self.scan_spread + self.scan_anisotropy)
        roundness = block_roundness(self.blocks, normal, self.intrinsics)
        tilt = tilt_of(normal)
        if not roundness <= BLOCK_ROUND:
            return PlaneEstimate(
                False, f"the texture's blocks are not round on the plane that rounds it (median anisotropy "
                f"{roundness:.3f}, at most {BLOCK_ROUND} for an isotropic texture)",
                normal=normal, tilt_deg=tilt, cue="texture",
            )  # fmt: skip
        judged = self._fit(isotropic_texture_spreads, self.evidence, normal, boot_xatol=TEXTURE_BOOT_XATOL)
        if judged.trusted:
            return replace(judged, reason=f"{judged.reason}, round in every block")
        return judged


def _texture_fit(
    spreads: Callable[..., np.ndarray],
    blocks: TextureWindows,
    resampled: list[TextureWindows],
    mask: np.ndarray,
    pix: np.ndarray,
    intrinsics: Intrinsics,
    evidence: str,
    start: np.ndarray | None = None,
    boot_xatol: float = 1e-5,
    scan: np.ndarray | None = None,
) -> PlaneEstimate:
    """The plane minimising `spreads` (`texture_spreads` or `isotropic_texture_spreads`) of the blocks (from the
    coarse scan, its costs given as `scan` when known, or refined from `start`), refitted on each of the
    `resampled` blocks for its bootstrap (to `boot_xatol` in tan(tilt)), judged."""
    normal = fit_normal(partial(spreads, blocks, intrinsics=intrinsics), start, scan=scan)
    tilt = tilt_of(normal)
    base = PlaneEstimate(False, "", normal=normal, tilt_deg=tilt, cue="texture")
    if not line_outside_region(normal, pix, intrinsics):
        return replace(base, reason="the estimated horizon crosses or grazes the region")
    boot = [fit_normal(partial(spreads, sample, intrinsics=intrinsics), normal, boot_xatol) for sample in resampled]
    return _judged(base, boot, mask, pix, intrinsics, evidence)


# ---------------------------------------------------------------------------------------------------------------
# A periodic texture: the frequency of its strongest rhythm, alike on the plane


@dataclass(frozen=True)
class WindowPeaks:
    """Overlapping windows of the region and the strongest frequency of each one's spectrum, in full-image pixels."""

    u: np.ndarray  # N window centre x
    v: np.ndarray  # N window centre y
    freq: np.ndarray  # Nx2 the peak's frequency (cycles per pixel, x and y), on the half plane (sign is arbitrary)
    size: float  # the window's side (full-image pixels), for the bootstrap's clusters

    def subset(self, keep: np.ndarray) -> WindowPeaks:
        return WindowPeaks(self.u[keep], self.v[keep], self.freq[keep], self.size)


def _window_grid(mask: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """(y N, x N): centres of `size`-pixel windows wholly inside `mask`, every size / 4 (finer steps add windows
    that share almost all their pixels), the step widened so there are at most FREQ_MAX_WINDOWS (the FFTs' cost)."""
    inside = cv2.erode(mask.astype(np.uint8), np.ones((size + 1, size + 1), np.uint8), borderValue=0) > 0
    ys, xs = np.nonzero(inside)
    if len(xs) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    base = size // 4
    step = max(base, math.ceil(base * math.sqrt(len(xs) / base**2 / FREQ_MAX_WINDOWS)))
    grid_y, grid_x = np.meshgrid(np.arange(ys.min(), ys.max() + 1, step), np.arange(xs.min(), xs.max() + 1, step))
    keep = inside[grid_y, grid_x]
    return grid_y[keep], grid_x[keep]


def _half_spectra(patches: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N x n x (n/2 + 2) power, fx, fy in bins): the power spectra of the patches zero padded to n x n, for the
    frequencies fx >= -1 (a real patch's spectrum is symmetric, so half of it is all of it; the column fx = -1,
    mirrored from fx = 1, is there for the peaks' parabolas), fy centred (row n / 2 is fy = 0)."""
    spectrum = np.fft.rfft2(patches, s=(n, n))
    power = (spectrum.real**2 + spectrum.imag**2)[:, (np.arange(n) + n // 2) % n]  # rows fy = -n/2 .. n/2 - 1
    mirror = power[:, (n - np.arange(n)) % n, 1]  # P(fy, -1) = P(-fy, 1)
    power = np.concatenate([mirror[:, :, None], power], axis=2)
    fy, fx = np.meshgrid(np.arange(n) - n // 2, np.arange(-1, n // 2 + 1), indexing="ij")
    return power, fx, fy


def _peak_of(power: np.ndarray, valid: np.ndarray, weight: np.ndarray) -> tuple[float, float] | None:
    """(fx, fy) in bins: the bin among `valid` where `power` (from `_half_spectra`) times `weight` (the same shape)
    is greatest, refined by a parabola through the log power of its neighbours (a tenth of a bin; the bins alone
    would quantise the foreshortening); None at the spectrum's edge."""
    rows, cols = power.shape
    iy, ix = divmod(int(np.argmax(np.where(valid, power * weight, 0.0))), cols)
    if not (1 <= iy < rows - 1 and 1 <= ix < cols - 1):
        return None
    near = np.log(power[iy - 1 : iy + 2, ix - 1 : ix + 2] + 1e-12)
    curve_x = near[1, 0] - 2 * near[1, 1] + near[1, 2]
    curve_y = near[0, 1] - 2 * near[1, 1] + near[2, 1]
    dx = 0.5 * (near[1, 0] - near[1, 2]) / curve_x if curve_x < 0 else 0.0
    dy = 0.5 * (near[0, 1] - near[2, 1]) / curve_y if curve_y < 0 else 0.0
    return ix - 1 + float(np.clip(dx, -0.5, 0.5)), iy - rows // 2 + float(np.clip(dy, -0.5, 0.5))


@dataclass(frozen=True)
class WindowSpectra:
    """The power spectra of the region's FREQ_WINDOW-pixel windows (on a TEXTURE_EDGE copy) and where each window
    is: what `window_peaks` reads, once per photo for both of `frequency_estimate`'s readings."""

    cx: np.ndarray  # N window centres x, work pixels
    cy: np.ndarray  # N window centres y
    power: np.ndarray  # N x n x (n/2 + 2), from `_half_spectra`
    valid: np.ndarray  # n x (n/2 + 2): the half plane above FREQ_LOW cycles a window
    radius: np.ndarray  # n x (n/2 + 2): cycles a window
    scale: float  # work pixels per full-image pixel


def window_spectra(image: np.ndarray, mask: np.ndarray) -> WindowSpectra:
    """The textured windows inside the region and their spectra. image: HxWx3 uint8; mask: HxW bool."""
    gray, small_mask, scale = grey_copy(image, mask, TEXTURE_EDGE)
    size = FREQ_WINDOW
    cy, cx = _window_grid(small_mask, size)
    half = size // 2
    patches = np.zeros((len(cx), size, size))
    for k, (y, x) in enumerate(zip(cy, cx, strict=True)):
        patches[k] = gray[y - half : y - half + size, x - half : x - half + size]
    patches -= patches.mean(axis=(1, 2), keepdims=True)
    textured = patches.std(axis=(1, 2)) >= MIN_WINDOW_CONTRAST
    hann = np.hanning(size + 2)[1:-1]
    power, fx, fy = _half_spectra(patches[textured] * np.outer(hann, hann), size * FREQ_PAD)
    radius = np.hypot(fx, fy) / FREQ_PAD
    valid = ((fx > 0) | ((fx == 0) & (fy > 0))) & (radius >= FREQ_LOW) & (radius < size / 2)
    return WindowSpectra(cx[textured], cy[textured], power, valid, radius, scale)


def window_peaks(spectra: WindowSpectra, by_frequency: bool = False) -> WindowPeaks:
    """The strongest frequency of each window's spectrum (`window_spectra`), in full-image pixels: by power, or, for
    `frequency_estimate`'s second reading, by power times frequency."""
    size, scale = FREQ_WINDOW, spectra.scale
    weight = spectra.radius if by_frequency else np.ones_like(spectra.radius)
    us, vs, freqs = [], [], []
    for k, (y, x) in enumerate(zip(spectra.cy, spectra.cx, strict=True)):
        peak = _peak_of(spectra.power[k], spectra.valid, weight)
        if peak is not None:
            us.append(x)
            vs.append(y)
            freqs.append(np.array(peak) / (size * FREQ_PAD) * scale)  # cycles per work -> full-image pixel
    if not us:
        return WindowPeaks(np.zeros(0), np.zeros(0), np.zeros((0, 2)), size / scale)
    u = (np.array(us, np.float64) + 0.5) / scale - 0.5
    v = (np.array(vs, np.float64) + 0.5) / scale - 0.5
    return WindowPeaks(u, v, np.array(freqs), size / scale)


def plane_frequencies(peaks: WindowPeaks, normals: np.ndarray, intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """(K bool: the plane is in front of every window, KxNx2: each window's peak frequency on each plane (normals
    Kx3), cycles per plane unit along `plane_axes`; meaningless where the plane is behind). A plane wave f on the
    plane is, near a pixel, the image wave J^T f (J: the local Jacobian image -> plane), so the plane's frequency
    is J^-T times the image's."""
    rays = _rays(intrinsics, peaks.u, peaks.v)
    front, normals = _in_front(normals, rays)
    g = plane_jacobians(normals, intrinsics, rays)
    a, b, c, d = g[..., 0, 0], g[..., 0, 1], g[..., 1, 0], g[..., 1, 1]
    det = a * d - b * c
    wx, wy = peaks.freq[:, 0], peaks.freq[:, 1]
    return front, np.stack([(d * wx - c * wy) / det, (a * wy - b * wx) / det], axis=-1)  # J^T f = w, closed form


def frequency_deviation(f: np.ndarray) -> np.ndarray:
    """KxNx2 -> KxN: each plane frequency's squared distance to the common one of its row, as a share of its
    length squared; the sign of each is free (a spectrum's peaks come in pairs +-f), so the nearer of +-f counts.
    The common frequency: the main axis of the frequencies' outer products (the sign-free mean), then a robust
    mean of those aligned to it."""
    _, vectors = np.linalg.eigh(np.einsum("kni,knj->kij", f, f))
    axis = vectors[:, :, -1]  # Kx2
    aligned = f * np.where(np.einsum("kni,ki->kn", f, axis) < 0, -1.0, 1.0)[..., None]
    common = np.median(aligned, axis=1)  # Kx2
    for _ in range(2):  # reweight: windows whose peak is another rhythm (a harmonic, the other threads) drop out
        d2 = np.sum((aligned - common[:, None]) ** 2, axis=2) / np.maximum((common**2).sum(axis=1), 1e-300)[:, None]
        weight = 1.0 / (1.0 + d2 / FREQ_SCALE**2)
        common = (aligned * weight[..., None]).sum(axis=1) / weight.sum(axis=1, keepdims=True)
    return np.sum((aligned - common[:, None]) ** 2, axis=2) / np.maximum((common**2).sum(axis=1), 1e-300)[:, None]


def frequency_spreads(peaks: WindowPeaks, normals: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """K: how unlike the windows' plane frequencies are on each plane (normals Kx3): the mean Cauchy loss of their
    relative deviations at the scale FREQ_SCALE (windows whose peak is another rhythm cost a bounded amount instead
    of dragging the plane); inf where the plane is behind a window."""
    front, f = plane_frequencies(peaks, normals, intrinsics)
    spread = np.mean(np.log1p(frequency_deviation(f) / FREQ_SCALE**2), axis=1)
    return np.where(front, spread, math.inf)


def _agreement(peaks: WindowPeaks, normal: np.ndarray, intrinsics: Intrinsics) -> float:
    """The share of the windows whose plane frequency is within FREQ_INLIER of the common one on `normal`."""
    front, f = plane_frequencies(peaks, normal[None], intrinsics)
    return float(np.mean(frequency_deviation(f)[0] < FREQ_INLIER**2)) if front[0] else 0.0


def peak_clusters(peaks: WindowPeaks) -> list[np.ndarray]:
    """The windows grouped by the window-sized cell their centre falls in: the bootstrap's units (windows every
    quarter window share most of their pixels, so one by one they would count the same texture many times)."""
    if len(peaks.u) == 0:
        return []
    cell = np.floor(peaks.u / peaks.size).astype(int) * 100_000 + np.floor(peaks.v / peaks.size).astype(int)
    return [np.flatnonzero(cell == c) for c in np.unique(cell)]


def frequency_estimate(
    image: np.ndarray, mask: np.ndarray, pix: np.ndarray, intrinsics: Intrinsics, reread: bool = True
) -> PlaneEstimate:
    """The plane on which the texture's strongest rhythm has one frequency everywhere (a weave's threads, any
    periodic pattern too fine or too regular for edges and blobs), judged: most windows must agree on the plane
    frequency (FREQ_AGREE within FREQ_INLIER), else the rhythm is not one periodic texture. With `reread`, where
    the windows' strongest peaks do not agree, their strongest by power times frequency are read the same way: a
    slight defocus and a texture's broad, coarse variation both favour low frequencies, and under a blur of 0.9 px
    a weave's threads (its finest rhythm) lost to a coarser one in most windows. Only as the rhythm's own turn,
    never first and never to sharpen or arbitrate other cues (`third_cues`): weighed so, a tile's harmonics on a
    steep plane can agree on a wrong plane (through a tone curve, tiles at 75 degrees read as 27.6, and that sharp
    rhythm overruled their right edges; docs/RECTIFY.md, "Through a camera")."""
    spectra = window_spectra(image, mask)
    strongest, disagreed = rhythm_estimate(window_peaks(spectra), mask, pix, intrinsics)
    if not (disagreed and reread):
        return strongest
    finest, _ = rhythm_estimate(window_peaks(spectra, by_frequency=True), mask, pix, intrinsics)
    return finest if finest.trusted else strongest


def rhythm_estimate(
    peaks: WindowPeaks, mask: np.ndarray, pix: np.ndarray, intrinsics: Intrinsics
) -> tuple[PlaneEstimate, bool]:
    """`frequency_estimate` on one reading of the windows' peaks, and whether it declined because too few windows
    agreed on one rhythm."""
    if len(peaks.u) < FREQ_MIN_WINDOWS:
        return PlaneEstimate(
            False, f"too few windows to compare the texture's rhythm ({len(peaks.u)})", cue="frequency"
        ), False
    # first fitted on an even subsample of the windows: where even that finds no common rhythm (stone, grain) the
    # cue declines at a third of the cost; else the fit is polished on all the windows from there
    few = peaks.subset(np.linspace(0, len(peaks.u) - 1, min(len(peaks.u), FREQ_SCAN_WINDOWS)).astype(int))
    normal = fit_normal(partial(frequency_spreads, few, intrinsics=intrinsics), None, xatol=FREQ_BOOT_XATOL)
    if _agreement(few, normal, intrinsics) >= FREQ_AGREE - FREQ_EARLY:
        normal = fit_normal(partial(frequency_spreads, peaks, intrinsics=intrinsics), normal)
    tilt = tilt_of(normal)
    base = PlaneEstimate(False, "", normal=normal, tilt_deg=tilt, cue="frequency")
    agree = _agreement(peaks, normal, intrinsics)
    if agree < FREQ_AGREE:  # stone, grain, joints: no single rhythm that is periodic on the plane
        return replace(base, reason=f"the texture has no one periodic rhythm ({agree:.0%} of windows agree)"), True
    if not line_outside_region(normal, pix, intrinsics):
        return replace(base, reason="the estimated horizon crosses or grazes the region"), False
    rng = np.random.default_rng(SEED)
    clusters = peak_clusters(peaks)
    boot = []
    for _ in range(FREQ_BOOTSTRAP):  # resample the clusters of windows, refit from the estimate
        drawn = rng.choice(len(clusters), len(clusters))
        sample = peaks.subset(np.concatenate([clusters[k] for k in drawn]))
        # a thousandth in tan(tilt) is a few hundredths of a degree: far below any spread that matters
        boot.append(
            fit_normal(partial(frequency_spreads, sample, intrinsics=intrinsics), normal, xatol=FREQ_BOOT_XATOL)
        )
    return _judged(base, boot, mask, pix, intrinsics, f"the rhythm of {len(peaks.u)} windows"), False
