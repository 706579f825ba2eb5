"""Model stage: the manipulator's data (``data``, ``flight``) -> pinocchio dynamics
(``dynamics``) -> the paper's semi-analytic theory (``theory``), a full multibody simulation
(``simulate``), both at one attitude (``predict``); the arm in orbit (``space``); parameter
uncertainty (``uncertainty``). Knows nothing of video, reports or the command line."""
