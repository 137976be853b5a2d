"""Studies of the method on real rigs, run by ``calib-app study`` (docs/objective-study.md).

``objectives``: the candidate objectives (edge alignment at several widths, NID of intensity, oriented gradients,
their sums, the mean over frames); ``search``: the compass search that finds an objective's local optimum;
``frames``: the study's frames read through the rig reader; ``single`` / ``multi``: the single-frame and
multi-frame measurements with their frame selections; ``records``: the resumable JSON-lines file;
``summarise``: the markdown tables of the docs.
"""
