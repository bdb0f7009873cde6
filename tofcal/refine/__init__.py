"""Per-shot refinement of a floating (OIS) camera from the scene itself: ToF points, dense flow
from a rigid bridge camera, RANSAC PnP and Levenberg-Marquardt (:mod:`tofcal.refine.shot`;
the job over a capture set: :mod:`tofcal.refine.job`; docs/refine.md)."""
