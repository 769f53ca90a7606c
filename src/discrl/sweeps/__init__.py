"""Many runs: the plan and its local pool of processes (``sweep``), the Ray backend (``cluster``), the sweep's
``sweep.json`` (``manifest``), and where each run stands (``status``)."""
