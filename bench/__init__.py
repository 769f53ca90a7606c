"""discrl's benchmarks: ``python -m bench.speed`` (the suite), ``bench.ab`` (two revisions against each
other), ``bench.gpu`` (a GPU against the CPU) and ``bench.eval_share`` (evaluation's share of the wall
time), run from the repository root.

``bench.harness`` holds what they share (timing, tables, the machine, the report files);
``bench.workload`` the trainer's phase inputs outside a trainer; ``bench.sections`` one module per
section of the suite. Every timed call is one of discrl's own functions, so a benchmark cannot drift
from the code it claims to time.
"""
