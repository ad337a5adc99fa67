"""``scaffold sweep``: the same stages over many seeds (and settings), each trial a whole stack.

Why: one run of a stage is one draw. The caregiver's seeded variability, perception noise and
the physics make every run's learner different (the README's "the spread between runs is the
honest error bar"), so a figure is a finding only with its interval over seeds.

- spec.py: seeds, stages, ``--set``/``--grid`` checked against the stages' parsers; the trials
- trial.py: one trial's own stack and its stages as ``scaffold run`` subprocesses
- figures.py: what each stage's JSON measures, intervals over seeds
- resume.py, files.py: what a sweep left on disk, reused on resume; the progress line
- runner.py: Dask, on a LocalCluster or an external scheduler
- summary.py: summary.json, summary.md and the plots
- core.py: ``run_sweep`` and the exit code

The command line is orchestrator/cli/sweep.py; this package imports no CLI.
"""

from orchestrator.sweep.core import exit_code, run_sweep
from orchestrator.sweep.figures import (
    FIGURES,
    SKIP_GENERIC,
    FigureSpec,
    Measure,
    calibrate_figures,
    completion_groups,
    curriculum_figures,
    curve,
    explore_figures,
    extract,
    figure_stats,
    generic_figures,
    grasp_figures,
    imitate_figures,
    imitation_eval_figures,
    observe_figures,
    rate,
    summarise_figures,
    train_figures,
    trial_figures,
    value,
)
from orchestrator.sweep.files import RESULT, _read_json, _write_json
from orchestrator.sweep.resume import (
    Progress,
    fmt_duration,
    is_reusable,
    plan_resume,
    progress_line,
    read_docs,
    read_result,
)
from orchestrator.sweep.runner import DaskRunner, Runner, cluster_info, local_cluster
from orchestrator.sweep.spec import (
    BUS_ENV,
    MAX_TRIALS,
    PROJECT_ROOT,
    RESERVED,
    SECTIONS,
    SEEDED_DEMOS,
    StageParsers,
    SweepPlan,
    SweepUsageError,
    TrialSpec,
    all_flags,
    build_trials,
    check_stage_argv,
    config_class,
    env_name,
    format_seeds,
    grid_points,
    normalise_key,
    parse_assignment,
    parse_bool,
    parse_grid_item,
    parse_seeds,
    parse_stages,
    point_label,
    service_env,
    settings_for,
    stage_flags,
    trial_ids,
)
from orchestrator.sweep.summary import (
    build_summary,
    summary_md,
    trial_entry,
    write_plots,
    write_summary,
)
from orchestrator.sweep.trial import (
    PORT_ATTEMPTS,
    STAGE_KILL_GRACE_S,
    StackStartError,
    StageOutcome,
    TrialStack,
    _set_aside,
    failed_result,
    free_port,
    last_json,
    listening_sockets,
    run_stage,
    run_trial,
    stage_argv,
    start_stack,
    trial_env,
)

__all__ = [
    "BUS_ENV", "FIGURES", "MAX_TRIALS", "PORT_ATTEMPTS", "PROJECT_ROOT", "RESERVED", "RESULT",
    "SECTIONS", "SEEDED_DEMOS", "SKIP_GENERIC", "STAGE_KILL_GRACE_S", "DaskRunner",
    "FigureSpec", "Measure", "Progress", "Runner", "StackStartError", "StageOutcome",
    "StageParsers", "SweepPlan", "SweepUsageError", "TrialSpec", "TrialStack", "_read_json",
    "_set_aside", "_write_json", "all_flags", "build_summary", "build_trials",
    "calibrate_figures", "check_stage_argv", "cluster_info", "completion_groups",
    "config_class", "curriculum_figures", "curve", "env_name", "exit_code", "explore_figures",
    "extract", "failed_result", "figure_stats", "fmt_duration", "format_seeds", "free_port",
    "generic_figures", "grasp_figures", "grid_points", "imitate_figures",
    "imitation_eval_figures", "is_reusable", "last_json", "listening_sockets", "local_cluster",
    "normalise_key", "observe_figures", "parse_assignment", "parse_bool", "parse_grid_item",
    "parse_seeds", "parse_stages", "plan_resume", "point_label", "progress_line", "rate",
    "read_docs", "read_result", "run_sweep", "run_stage", "run_trial", "service_env",
    "settings_for", "stage_argv", "stage_flags", "start_stack", "summarise_figures",
    "summary_md", "train_figures", "trial_entry", "trial_env", "trial_figures", "trial_ids",
    "value", "write_plots", "write_summary",
]
