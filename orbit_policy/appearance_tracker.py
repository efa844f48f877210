"""A colour-free camera-yaw tracker: it learns the subject's look from the operator's box.

At shot start the operator frames the subject (commercial follow modes: a box drawn around it
on the first image; in the sim the box of the subject's segmentation, see
:meth:`orbit_sim.world.World.operator_view`; on a drone the tracker node's ``operator_box``).
The tracker learns a colour model of that box against the rest of the image: pixel counts over
8x8x8 RGB bins inside the box (spread over neighbouring bins, for sensor noise) and outside
it, whose ratio n_in / (n_in + n_out) is P(subject | colour) with the subject's true share of
the image as the prior (histogram back-projection, as in CamShift), so any colour of subject
works and nothing about orange is assumed; a colour that the background shows as often as the
subject does scores 0.5 or less, so noise, blur and look-alike distractors do not pass for it.
Each step the back-projection is thresholded inside a gate around where the subject was last
seen, the pieces are joined by a dilation, and the component with the most probability mass
near the gate's centre, and not more than twice the last box's size, gives the bearing,
exactly as the colour tracker's blob does. The background model follows the scene (the orbit
turns the background behind the subject; the whole image counts as background while nothing is
found); the subject model moves slowly from the operator's. No component of ``min_blob_px``
pixels means lost: hold, then scan, with the gate opened to the whole image, as
:class:`orbit_policy.tracker.YawTracker` does. Onboard: numpy and OpenCV only.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from orbit_policy.tracker import Detection, TrackerConfig, YawTracker

BINS = 8
"""Histogram bins per RGB channel."""
SHIFT = 5
"""8-bit level to bin: ``level >> SHIFT`` (256 / 2**5 = 8 bins)."""
THRESHOLD = 0.3
"""P(subject | colour) above which a pixel is the subject's (the subject's pixels are few, so
the posterior of its own colours is lowered by every background pixel that shares them)."""
BACKGROUND_RATE = 0.2
"""Per-step blend of the current background's counts into the background model."""
SUBJECT_RATE = 0.05
"""Per-step blend of the tracked subject's counts into the subject model."""
GROWTH = 2.0
"""Largest growth of the subject's box per side between two images (plus 4 px)."""
GATE_PX = (12, 30)
"""Least and largest half-width of the search gate (px)."""


def _bins(rgb: np.ndarray) -> np.ndarray:
    """Bin index (H, W) int of each pixel."""
    q = rgb >> SHIFT
    return (q[..., 0].astype(np.intp) * BINS + q[..., 1]) * BINS + q[..., 2]


def _hist(bins: np.ndarray, mask: np.ndarray, smooth: bool = False) -> np.ndarray:
    """Histogram (BINS**3,) of the masked pixels, in pixel counts; ``smooth``
    spreads each count over the neighbouring bins ([1, 2, 1] per channel) so that a few
    pixels stand for their colour under sensor noise."""
    h = np.bincount(bins[mask], minlength=BINS**3).astype(np.float64)
    if smooth:
        h = h.reshape(BINS, BINS, BINS)
        for axis in range(3):
            p = np.pad(h, [(1, 1) if a == axis else (0, 0) for a in range(3)])
            lo, mid, hi = (np.take(p, range(i, i + BINS), axis=axis) for i in range(3))
            h = 0.25 * lo + 0.5 * mid + 0.25 * hi
        h = h.ravel()
    return h


class AppearanceTracker(YawTracker):
    """Keeps the subject framed by its learned look; same interface as :class:`YawTracker`."""

    wants_operator_box = True

    def __init__(self, cfg: TrackerConfig) -> None:
        super().__init__(cfg)
        self._fg: np.ndarray | None = None
        self._bg = np.zeros(BINS**3)
        self._box = (0, 0, cfg.image_size, cfg.image_size)
        self.score = 0.0
        """Probability mass of the last detection near the gate's centre (0: lost)."""

    def reset(self) -> None:
        """Forget the track and the model (new episode: the operator frames again)."""
        super().reset()
        self._fg = None
        self._box = (0, 0, self.cfg.image_size, self.cfg.image_size)
        self.score = 0.0

    def start(self, rgb: np.ndarray, box: tuple[int, int, int, int]) -> None:
        """Learn the subject from the operator's box (x, y, w, h px) on the first image; an
        empty box leaves the tracker without a model (it never detects, so it holds and scans)."""
        x, y, w, h = box
        if w <= 0 or h <= 0:
            return
        bins = _bins(rgb)
        inside = np.zeros(bins.shape, bool)
        inside[y:y + h, x:x + w] = True
        self._fg, self._bg = _hist(bins, inside, smooth=True), _hist(bins, ~inside)
        self._box = box

    def _ratio(self) -> np.ndarray:
        """P(subject | colour bin) from the two models' pixel counts."""
        return self._fg / (self._fg + self._bg + 1e-9)

    def _learn_background(self, bins: np.ndarray, mask: np.ndarray) -> None:
        self._bg = (1 - BACKGROUND_RATE) * self._bg + BACKGROUND_RATE * _hist(bins, mask)

    def _gate(self, shape: tuple[int, int]) -> np.ndarray:
        """Where the subject may be: around its last box, or everywhere once it is lost."""
        gate = np.zeros(shape, np.uint8)
        if self.lost_steps > 0:
            gate[:] = 1
            return gate
        x, y, w, h = self._box
        half_w = min(max(GATE_PX[0], 2 * w), GATE_PX[1])
        cx = x + w // 2
        gate[max(0, y - 2 * h - 2):y + 3 * h + 2, max(0, cx - half_w):cx + half_w + 1] = 1
        return gate

    def detect(self, rgb: np.ndarray) -> Detection | None:
        """The subject's bearing error, or None when nothing in the gate looks like it."""
        if self._fg is None:
            return None
        bins = _bins(rgb)
        prob = self._ratio()[bins]
        mask = ((prob > THRESHOLD) & self._gate(prob.shape).astype(bool)).view(np.uint8)
        on = mask.astype(bool)
        joined = cv2.dilate(mask, np.ones((3, 3), np.uint8))
        n, labels, _, centres = cv2.connectedComponentsWithStats(joined)
        x, y, w, h = self._box
        aim = np.array([x + w / 2, y + h / 2])
        spread = float(min(max(GATE_PX[0], 2 * w), GATE_PX[1]))
        best, best_score = 0, 0.0
        for k in range(1, n):  # component 0 is the rest of the image
            member = (labels == k) & on
            pixels = int(member.sum())
            if pixels < self.cfg.min_blob_px:
                continue
            _, _, kw, kh = cv2.boundingRect(member.view(np.uint8))
            if kw > GROWTH * w + 4 or kh > GROWTH * h + 4:
                continue  # the subject grows slowly as the UAV closes in: not this one
            d2 = float(np.sum((centres[k] - aim) ** 2))
            score = float(prob[member].sum())
            if self.lost_steps == 0:
                score *= math.exp(-d2 / (2 * spread**2))
            if score > best_score:
                best, best_score = k, score
        self.score = best_score
        if best == 0:  # nothing here is the subject: all of it is background
            self._learn_background(bins, np.ones(bins.shape, bool))
            return None
        member = (labels == best) & on
        bx, by, bw, bh = cv2.boundingRect(member.view(np.uint8))
        self._box = (bx, by, bw, bh)
        outside = np.ones(bins.shape, bool)
        outside[by:by + bh, bx:bx + bw] = False
        self._learn_background(bins, outside)
        self._fg = (1 - SUBJECT_RATE) * self._fg + SUBJECT_RATE * _hist(bins, member, True)
        columns = member.sum(axis=0)
        cx = float(columns @ self._column_centres) / max(int(columns.sum()), 1)
        u = 2.0 * cx / rgb.shape[1] - 1.0
        return Detection(math.atan(-u * self._tan_half), int(member.sum()))
