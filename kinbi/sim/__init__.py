"""The ground floor of simulation, below the robots and the controllers.

``timing`` (physics step, substeps, control period: defined once), ``scene`` (floor, table,
light, camera and whatever rig is mounted, in one ``MjSpec``), ``render`` (the OSMesa default
and the offscreen renderer) and ``lie`` (SO(3)/SE(3) helpers on Pinocchio, wxyz quaternions).
Nothing here imports another kinbi package but :mod:`kinbi.errors`.
"""
