"""Do no harm on registration: whether every later scan's placement is pinned to about a pixel by its own evidence.

Every map measured from turned scans (the scans' mean albedo, the photometric normals, the height integrated from
them, the gloss fitted to their glints) compares the scans pixel by pixel, so it is only as good as the placements:
the mean of four scans placed a few pixels apart mixes four places of the sample (on synthetic training sets a
leather misplaced by 8 px lost 4.6 dB to the scan itself) while the per-pixel Lambertian misfit does not see it.
There is no truth at run time, so the judgement rests on what registration itself measured (`Placement`):

- a placement the colour texture refined (``method`` "silhouette+colour") is pinned by a lighting-invariant
  correlation peak: trusted;
- a placement fixed by the outline alone (``method`` "silhouette": no colour texture to refine on) is pinned only as
  well as the two outlines agree. Two binary outlines of one shape, registered exactly, still miss each other by
  their pixelation: 0.37-0.65 px RMS on the registration grid over the well-registered outline-only placements of the
  training sets. An RMS residual above `OUTLINE_RESIDUAL_MAX` means the outlines differ in shape (a rim shadow or
  lift on one side, a roundish outline the fit slid along), so they no longer fix the placement to a pixel: doubtful.
  When registration took the lamp's rim shadow out of the outlines (`Registration.shadow_px` > 0), the residual is
  that of the trimmed outlines, which the placements were fitted to;
- a sample that fills the frame (``method`` "texture": no outline) has no outline to check: not judged.

`usdmat.measure.build` applies the verdict to sets of three turns or more (`GATED_TURNS`) and records it for a
half-turn pair, whose mean albedo lost nothing to such placements on training pairs.

The residual is compared on the grid it was measured on (`usdmat.measure.register.FINE_SIDE` px a side at most): the
pixelation floor is a property of that grid, not of the scan's resolution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["OUTLINE_RESIDUAL_MAX", "RegistrationVerdict", "judge_registration"]

#: Largest RMS distance (px of the registration grid) between two registered outlines for a placement found by the
#: outline alone to be trusted. Chosen on training sets only (seeds 970000-970029, 971000-971029, 972000-972039 of
#: leather, satin and vinyl, 973000-973019 of knit and felt; 115 registered, the benchmark's seeds never used): at
#: 0.65-1.0 px no set registered under 0.5 px was refused; 0.8 px refused 18 sets, 15 of them misregistered by over
#: 1.5 px and one by 0.69 px (docs/measured_capture.md).
OUTLINE_RESIDUAL_MAX = 0.8


@dataclass(frozen=True)
class RegistrationVerdict:
    """Whether the registration is trusted for measuring, and on what evidence.

    Attributes
    ----------
    trusted : bool, False when any later scan's placement is doubtful
    doubtful : tuple of int, the indices of the doubtful scans
    reason : str, one sentence naming the evidence (for report.json)
    evidence : tuple of dict, per later scan: index, method, residual_px (full resolution), residual_grid_px (on the
        registration grid), texture_ncc, verdict ("trusted", "doubtful" or "not judged")
    residual_max : float or None, the threshold used (None: the gate is off)
    """

    trusted: bool
    doubtful: tuple
    reason: str
    evidence: tuple
    residual_max: float | None

    def to_dict(self) -> dict:
        return {"trusted": self.trusted, "doubtful_scans": list(self.doubtful), "reason": self.reason,
                "outline_residual_max_px": self.residual_max, "evidence": [dict(e) for e in self.evidence]}


def _num(x: float):
    return None if not np.isfinite(x) else round(float(x), 4)


def judge_registration(registration, *, residual_max: float | None = OUTLINE_RESIDUAL_MAX,
                       names=None) -> RegistrationVerdict:
    """Judge every later scan's placement from the registration's own evidence (no truth).

    Parameters
    ----------
    registration : `usdmat.measure.register.Registration`
    residual_max : float or None, `OUTLINE_RESIDUAL_MAX` by default (px of the registration grid); None trusts every
        placement (the gate is off)
    names : sequence of str or None, how the reason names the scans (default "scan 1", ...)

    Returns
    -------
    RegistrationVerdict
    """
    from usdmat.measure.register import FINE_SIDE

    placements = registration.placements
    names = list(names) if names is not None else [f"scan {i}" for i in range(len(placements))]
    # the residual is measured on a grid at most FINE_SIDE px a side (`register`), and divided back to full resolution
    grid = min(1.0, FINE_SIDE / max(registration.shape))
    evidence, doubtful, words = [], [], []
    for p in placements[1:]:
        on_grid = p.residual_px * grid if np.isfinite(p.residual_px) else float("nan")
        if residual_max is None or p.method != "silhouette":
            verdict = "trusted" if p.method == "silhouette+colour" and residual_max is not None else "not judged"
        elif not np.isfinite(on_grid) or on_grid > residual_max:
            verdict = "doubtful"
            doubtful.append(p.index)
            words.append((names[p.index], "lost" if not np.isfinite(on_grid) else f"{on_grid:.2f} px"))
        else:
            verdict = "trusted"
        evidence.append({"index": p.index, "method": p.method, "residual_px": _num(p.residual_px),
                         "residual_grid_px": _num(on_grid), "texture_ncc": _num(p.texture_ncc), "verdict": verdict})
    if doubtful:
        which = ", ".join(f"{name} ({miss})" for name, miss in words)
        reason = (f"registration doubtful: {which} placed by the outline alone (no colour texture to refine on), "
                  f"whose outline misses {names[0]}'s by more than {residual_max:g} px RMS: the outlines differ in "
                  "shape, so they do not fix the placement to a pixel")
    elif residual_max is None:
        reason = "registration gate off"
    else:
        reason = (f"every later scan's placement is pinned by colour texture or by outlines that agree to "
                  f"{residual_max:g} px RMS")
    return RegistrationVerdict(not doubtful, tuple(doubtful), reason, tuple(evidence), residual_max)
