"""pipeline: high-speed footage of a manipulator ejection test -> a validated test record.

Stages (imports run one way): ``model`` (theory and simulation, knows nothing of video),
``render`` (synthetic footage from the model), ``track`` (footage -> measured
characteristics), ``report`` (comparisons and documents), composed by ``run`` and the CLI.
"""

__version__ = "0.1.0"
