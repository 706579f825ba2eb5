"""pipeline: high-speed footage of a manipulator ejection test -> a validated test record.

Stages (imports run one way, see README): ``model`` (theory and simulation, knows nothing of
video), ``render`` (synthetic footage from the model), ``track`` (footage -> measured
characteristics), ``report`` (comparisons and documents), composed per test by ``workflow``
and called by ``cli``; ``rig`` (the rig's files) and ``common`` (units, files, findings) below.
"""

__version__ = "0.1.0"
