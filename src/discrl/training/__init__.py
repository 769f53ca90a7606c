"""One run: the environments (``envs``, ``env_state``, ``samplers``), the phases of an iteration (``rollout``,
``prepare``, ``update``), evaluation (``evaluation``, ``background``), what happens to each finished row
(``observers``, ``callbacks``), the run folder and its checkpoints (``run_folder``, ``checkpoint``,
``folder_checks``, ``resample``), and the trainer that ties them (``trainer``, with ``persistence``)."""
