"""Reading finished or running run folders: the runs and their groups of seeds (``runs``), the paper's
statistics (``statistics``) and the cross-task aggregates (``aggregate``), runs cut to equal steps
(``equal_steps``), and the figures and tables (``plotting``, ``report``). Nothing here imports torch."""
