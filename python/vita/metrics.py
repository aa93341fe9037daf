"""The paper's metrics, as ``vita metrics`` computes them (the same Rust code):

- ``voc(values)``: the value-order correlation of one trajectory (Spearman rank correlation
  of the values with the frame index; ``variant="pearson"`` or ``"kendall"``).
- ``binvoc(expert, scripted)``: 1.0 if the expert dataset's VOC is above the scripted one's.
- ``iqm(scores, reps=10_000, confidence=0.95, seed=0)``: the interquartile mean with its
  stratified bootstrap percentile interval, ``(iqm, lower, upper)``; a 2-D array (or a list
  of arrays) holds one row of runs per task, the strata.
"""

from ._vita import binvoc, iqm, voc

__all__ = ["voc", "binvoc", "iqm"]
