"""What every layer shares and that knows nothing of RL: the settings and their checks (``config``), signal
scopes and the graceful stop (``signals``), one writer per folder (``locks``), torch's thread policy (``threads``).
Nothing here imports another folder of discrl."""
