"""Object-pose labels for demonstrations recorded without a simulator (``lerobot-ximitator-label-poses``).

:mod:`.markers` (ArUco markers in colour images) and :mod:`.tracking` (a mesh tracked in depth by ICP)
estimate; :mod:`.trajectory` fills short gaps and refuses long ones; :mod:`.label` runs them over a
LeRobot dataset and writes the labelled copy and its report.
"""
