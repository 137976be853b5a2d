"""The training-free edge method: LiDAR depth and reflectance outlines scored against image edges (``scorer``,
registered as ``edge``), its rotation-first plan and point-to-line refinement (``refine``), the wide-basin search
(``wide``), several frames of one rig together (``multi_frame``), restarts and their spread (``repeatability``) and
the choice between results of one frame (``pick``)."""
