"""What a restoration did to a scan's points against classic decoding and the truth (issue "do no harm").

All maps are ``(H, W)`` numpy arrays: phases with NaN where no point was made, ``reference`` the
true phase, ``mask`` the object pixels the reference covers. A point is *accurate* within ``tol``
(0.1 rad, SCAN_FORMAT "Coverage") of the reference and *wrong* when made but off by ``tol`` or more.

- ``accurate`` / ``wrong``: shares of the reference pixels;
- ``retention``: of the pixels the classic decode gets right, the share the model keeps right;
- ``keep_classic_ceiling``: the most a restorer can reach that keeps classic's phase on every pixel
  outside a ``restorable`` set (clipped or dark) and gets every restorable pixel right;
- ``mae_rad``: mean absolute phase error over the method's own points on the reference;
- ``unsure_precision`` / ``unsure_recall`` (``confidence_separation``): how well the points a
  confidence rule leaves out are the wrong ones among the points made without the rule.
"""
from __future__ import annotations

import numpy as np

TOL = 0.1  # rad


def _errors(phase: np.ndarray, reference: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    made = np.isfinite(phase) & mask & np.isfinite(reference)
    err = np.full(phase.shape, np.inf)
    err[made] = np.abs(phase[made].astype(np.float64) - reference[made].astype(np.float64))
    return made, err


def point_quality(phase: np.ndarray, reference: np.ndarray, mask: np.ndarray, tol: float = TOL) -> dict:
    """``accurate``, ``wrong`` (shares of the reference pixels), ``mae_rad`` over own points."""
    ref = mask & np.isfinite(reference)
    made, err = _errors(phase, reference, mask)
    n = max(int(ref.sum()), 1)
    return {"accurate": float((made & (err < tol)).sum() / n), "wrong": float((made & (err >= tol)).sum() / n),
            "mae_rad": float(err[made].mean()) if made.any() else float("nan")}


def retention(phase: np.ndarray, classic: np.ndarray, reference: np.ndarray, mask: np.ndarray, tol: float = TOL,
              region: np.ndarray | None = None) -> float:
    """Share of the pixels ``classic`` decodes within ``tol`` (inside ``region`` when given, e.g. the
    unclipped pixels) that ``phase`` also decodes within ``tol``."""
    made_c, err_c = _errors(classic, reference, mask)
    made_m, err_m = _errors(phase, reference, mask)
    right = made_c & (err_c < tol) & (region if region is not None else True)
    return float((right & made_m & (err_m < tol)).sum() / right.sum()) if right.any() else float("nan")


def keep_classic_ceiling(classic: np.ndarray, reference: np.ndarray, mask: np.ndarray, restorable: np.ndarray,
                         tol: float = TOL) -> float:
    """Accurate coverage (share of the reference pixels) of a restorer that leaves ``classic``'s phase
    as it is outside ``restorable (H, W)`` and decodes every restorable pixel within ``tol``: the
    ceiling of a restorer that does no harm by construction (keeps every unclipped pixel's frames),
    against which a floor on accurate coverage can be read."""
    ref = mask & np.isfinite(reference)
    made, err = _errors(classic, reference, mask)
    return float(((made & (err < tol)) | restorable)[ref].sum() / max(int(ref.sum()), 1))


def confidence_separation(ungated: np.ndarray, gated: np.ndarray, reference: np.ndarray, mask: np.ndarray,
                          tol: float = TOL) -> dict:
    """Precision and recall of "left out by the confidence rule" as a detector of wrong points.

    ``ungated``: the phase with every candidate point; ``gated``: with the rule applied (a subset).
    Precision: share of the left-out points that were wrong; recall: share of the wrong candidates left out.
    """
    made, err = _errors(ungated, reference, mask)
    left_out = made & ~np.isfinite(gated)
    wrong = made & (err >= tol)
    hit = int((left_out & wrong).sum())
    return {"unsure_precision": hit / int(left_out.sum()) if left_out.any() else float("nan"),
            "unsure_recall": hit / int(wrong.sum()) if wrong.any() else float("nan"),
            "left_out": int(left_out.sum()), "wrong_candidates": int(wrong.sum())}
