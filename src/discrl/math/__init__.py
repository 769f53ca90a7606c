"""The math, as pure functions and small classes that import nothing else of discrl: the advantage
estimators (``estimators``: GAE, GAE-V), the objectives (``objectives``: eq. (1)-(5), J_IS, J_KL, the value
loss), the networks (``policy``), the replay store and its packed table (``replay``), and the running
statistics (``normalization``)."""
