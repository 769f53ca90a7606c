"""Mutation testing of the modules whose mistakes cost most, each against its own tests (mutmut).

    python -m bench.mutation [MODULE ...]      # make mutation: every module below, one after another

For each module, mutmut changes the code one small edit at a time (an operator, a constant, a
comparison, a returned value) and runs the tests of that module that call the changed function; a
change that no test fails "survives". The shared settings are ``[tool.mutmut]`` in pyproject.toml;
this script gives each module its own test files and its own folder, ``mutants/MODULE/`` (git-ignored,
kept between runs, so a second run tries only what changed), because one mutmut configuration has one
test selection for every module. The tests run in one process (no xdist), stop at the first failure,
on one thread, without the tests marked slow. At the end, a table: per module the mutants killed
(or timed out), survived, and those that no selected test reaches.

``python -m mutmut results`` and ``python -m mutmut show NAME`` work from inside ``mutants/MODULE``'s
parent with that module's settings: ``python -m bench.mutation --mutmut MODULE show NAME``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# where each module lies, under src/discrl/
FOLDERS = {"estimators": "math", "objectives": "math", "checkpoint": "training", "locks": "common",
           "manifest": "sweeps", "resample": "training", "runs": "analysis", "statistics": "analysis",
           "aggregate": "analysis", "data_only": "training"}

# module (src/discrl/FOLDER/NAME.py) -> the test files that check it
MODULES: dict[str, list[str]] = {
    # the math
    "estimators": ["tests/test_estimators.py"],
    "objectives": ["tests/test_objectives.py"],
    # the files that keep data safe: their tests of seconds at most (without the end-to-end runs of the discrl
    # command and the tests that train a run first, a minute or more a mutant)
    "checkpoint": [*(f"tests/test_opening_files.py::test_{name}" for name in (
                       "the_python_api_refuses_a_crafted_pickle_without_running_it",
                       "a_format_1_file_loads_when_trusted_only",
                       "reads_in_threads_at_once_all_see_numpy_allowed",
                       "arrays_load_on_a_numpy_without_numpy_core_under_its_new_name",
                       "older_formats_are_migrated_step_by_step_to_the_current_one_when_trusted",
                       "first_good_checkpoint_passes_over_missing_and_damaged_files_and_says_why",
                       "first_good_checkpoint_reads_the_tensors_unless_told_not_to",
                       "first_good_and_newest_checkpoint_stop_at_a_file_that_needs_trust_instead_of_passing_over_it",
                       "newest_checkpoint_takes_the_longest_trained_in_any_order_and_warns_of_each_damaged_file",
                       "a_file_of_random_bytes_is_damaged_not_untrusted_and_the_previous_checkpoint_is_used",
                       "a_checkpoint_written_on_a_gpu_opens_on_the_cpu",
                       "a_file_with_python_objects_is_refused_in_words_and_loads_whole_when_trusted",
                       "a_crafted_pickle_is_refused_even_where_the_environment_tells_torch_to_load_pickles",
                       "only_torch_s_weights_only_refusal_in_either_wording_is_a_question_of_trust",
                       "a_format_3_file_s_simulators_are_migrated_to_arrays_when_trusted",
                       "a_torch_file_that_is_no_discrl_checkpoint_or_of_a_format_it_cannot_read_is_refused_in_words",
                       "a_file_of_format_2_on_without_its_checksum_is_corrupt_even_when_trusted")),
                   *(f"tests/test_reliability.py::test_{name}" for name in (
                       "save_load_and_learn_on_continue_bit_identical_through_the_python_api",
                       "a_checkpoint_cut_short_anywhere_is_caught",
                       "a_checkpoint_with_a_flipped_byte_is_caught",
                       "a_damaged_checkpoint_is_named_with_what_is_wrong",
                       "a_checksum_line_cut_short_is_named_so_after_a_checkpoint_or_alone",
                       "the_checksum_covers_every_byte_asked_for_whatever_the_chunks_it_is_read_in",
                       "the_window_that_torch_load_reads_through_is_the_bytes_before_the_checksum",
                       "the_window_refuses_a_seek_before_its_start_or_of_an_unknown_kind_in_words",
                       "a_disk_that_fails_while_reading_is_not_taken_for_a_damaged_checkpoint",
                       "a_good_checkpoint_that_torch_cannot_load_is_not_skipped_for_an_older_one",
                       "the_sweep_reads_a_checkpoint_s_counters_without_its_tensors_bytes",
                       "on_a_torch_without_skip_data_a_read_without_tensors_reads_them_all",
                       "on_macos_a_checkpoint_reaches_the_disk_with_f_fullfsync",
                       "a_folder_that_cannot_be_synced_does_not_fail_the_write",
                       "each_write_keeps_the_checkpoint_it_replaces_as_previous",
                       "where_the_file_system_has_no_hard_links_previous_is_a_copy_on_the_disk",
                       "a_write_that_fails_raises_its_own_error_and_leaves_the_old_checkpoints_alone",
                       "a_write_over_a_previous_that_is_the_same_file_leaves_no_temporary_link",
                       "on_windows_a_rename_refused_while_a_reader_has_the_file_open_is_tried_again",
                       "a_format_1_checkpoint_from_commit_a590bfd_loads_and_says_it_cannot_resume_exactly"))],
    # what torch.load may build beyond tensors, and the skip_data probe: its own file, and the reads of those
    # tests that open NumPy arrays under either NumPy's names or leave tensors' bytes unread
    "data_only": ["tests/test_data_only.py",
                  *(f"tests/test_opening_files.py::test_{name}" for name in (
                      "reads_in_threads_at_once_all_see_numpy_allowed",
                      "arrays_load_on_a_numpy_without_numpy_core_under_its_new_name",
                      "a_checkpoint_written_under_the_other_numpy_opens_without_trust",
                      "a_format_3_file_s_simulators_are_migrated_to_arrays_when_trusted")),
                  *(f"tests/test_reliability.py::test_{name}" for name in (
                      "the_sweep_reads_a_checkpoint_s_counters_without_its_tensors_bytes",
                      "on_a_torch_without_skip_data_a_read_without_tensors_reads_them_all"))],
    "locks": ["tests/test_locks.py", "tests/test_status.py"],
    "manifest": ["tests/test_manifest.py"],
    "resample": ["tests/test_resample.py",
                 "--deselect", "tests/test_resample.py::test_a_packed_run_goes_on_bit_identical_elsewhere",
                 "--deselect", "tests/test_resample.py::test_pack_refusals_are_one_line"],
    # the run-folder reader (without the tests that draw the report's figures, seconds a mutant each)
    "runs": ["tests/test_report.py", *(arg for name in (
        "seeds_that_stopped_at_different_steps_name_the_longest_beside_the_common_grid",
        "the_report_draws_disc_s_variants_of_a_task_side_by_side_as_fig_6_does",
        "runs_stopped_at_different_steps_also_compare_at_the_common_steps_and_at_any_steps",
        "the_command_writes_every_file_with_the_aggregate_statistics",
        "a_seed_run_twice_counts_once_the_longest_and_the_others_are_named",
        "one_seed_has_no_spread_and_a_maximum_at_the_first_evaluations_is_flagged",
        "the_common_steps_respect_sparser_grids",
        "a_report_without_a_task_of_the_paper_says_why_it_has_no_iqm")
        for arg in ("--deselect", f"tests/test_report.py::test_{name}"))],
    # its own tests and those of test_evaluation.py that call it (the rest start evaluation processes, minutes)
    "statistics": ["tests/test_statistics.py", "tests/test_evaluation.py::test_moving_average_is_trailing",
                   "tests/test_evaluation.py::test_max_average_return_on_a_common_grid"],
    "aggregate": ["tests/test_aggregate.py"],
}

# mutmut's exit codes (mutmut.stats.status_by_exit_code), grouped as the table shows them
KILLED = {1, 3, 36, 24, -24, 152, 255, -11, -9}  # a test failed, pytest broke, or the tests ran past the time limit
SURVIVED = {0}
NO_TESTS = {5, 33}


def mutants_dir(module: str) -> Path:
    return Path("mutants") / module


def configure(module: str) -> None:
    """mutmut's settings from pyproject.toml, with this module's file, tests and folder."""
    from mutmut import configuration

    base = configuration._load_config()
    folder = mutants_dir(module)
    configuration._config = dataclasses.replace(
        base,
        only_mutate=[f"src/discrl/{FOLDERS[module]}/{module}.py"],
        pytest_add_cli_args_test_selection=list(MODULES[module]),
        mutants_dir=folder,
        resolved_mutated_source_paths=[(Path.cwd() / folder / p).resolve() for p in base.source_paths],
    )


def run_mutmut(module: str, args: list[str]) -> None:
    """``mutmut ARGS`` for one module, in this process (called through ``--mutmut``)."""
    os.chdir(REPO)
    configure(module)
    # a process that a test starts (the discrl command) imports the mutated copy too; set here, not before
    # this process starts, as a folder on the path that does not exist yet is never looked at again
    os.environ["PYTHONPATH"] = os.pathsep.join([str(REPO / mutants_dir(module) / "src"),
                                                *filter(None, [os.environ.get("PYTHONPATH")])])
    from mutmut.__main__ import cli

    cli(args, standalone_mode=True)


def counts(module: str) -> Counter:
    """Killed, survived and unreached mutants of one module, from mutmut's records in its folder."""
    meta = mutants_dir(module) / "src" / "discrl" / FOLDERS[module] / f"{module}.py.meta"
    if not meta.exists():
        return Counter()
    exit_codes = json.loads(meta.read_text())["exit_code_by_key"].values()
    tally: Counter = Counter()
    for code in exit_codes:
        if code in KILLED:
            tally["killed"] += 1
        elif code in SURVIVED:
            tally["survived"] += 1
        elif code in NO_TESTS:
            tally["no tests"] += 1
        else:
            tally["not checked" if code is None else f"other ({code})"] += 1
    return tally


def survivors(module: str) -> list[str]:
    meta = mutants_dir(module) / "src" / "discrl" / FOLDERS[module] / f"{module}.py.meta"
    if not meta.exists():
        return []
    codes = json.loads(meta.read_text())["exit_code_by_key"]
    return sorted(name for name, code in codes.items() if code in SURVIVED | NO_TESTS)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("modules", nargs="*", metavar="MODULE", help=f"some of {', '.join(MODULES)} (default all)")
    parser.add_argument("--max-children", type=int, default=2, help="mutants tried at once (default 2)")
    parser.add_argument("--mutmut", nargs=argparse.REMAINDER, metavar="MODULE ARGS",
                        help="run one mutmut command with MODULE's settings, e.g. --mutmut locks show NAME")
    args = parser.parse_args(argv)
    if args.mutmut:
        module, *rest = args.mutmut
        run_mutmut(module, rest)
        return 0

    unknown = [m for m in args.modules if m not in MODULES]
    if unknown:
        parser.error(f"no such module: {' '.join(unknown)} (one of {', '.join(MODULES)})")
    args.modules = args.modules or list(MODULES)
    os.chdir(REPO)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    failed = []
    for module in args.modules:
        print(f"== {module}: src/discrl/{FOLDERS[module]}/{module}.py against {' '.join(MODULES[module])}", flush=True)
        done = subprocess.run([sys.executable, "-m", "bench.mutation", "--mutmut", module, "run",
                               "--max-children", str(args.max_children)], env=env, cwd=REPO)
        if done.returncode != 0:
            failed.append(module)
    print(f"\n{'module':<12} {'killed':>7} {'survived':>9} {'no tests':>9}  survivors")
    for module in args.modules:
        tally = counts(module)
        left = survivors(module)
        print(f"{module:<12} {tally['killed']:>7} {tally['survived']:>9} {tally['no tests']:>9}  "
              + (" ".join(name.split(".", 2)[-1] for name in left) or "-"))
    if failed:
        print(f"mutmut failed for: {' '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
