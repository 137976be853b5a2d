"""MaFreeI2P, the learned method: the network (``model``), the pose-based cost volume and its fused kernel
(``cost_volume``, ``native``), phase views for the tail consensus (``phase_views``) and the scorers ``learned`` and
``distance`` (``scorers``), registered with the engine's registry."""
