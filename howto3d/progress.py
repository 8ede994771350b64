"""Progress lines and outcomes of howto3d's Dagster runs, whichever engine executes them."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field

from dagster import DagsterEvent, InitLoggerContext, LoggerDefinition, logger

Printer = Callable[[str], None]


def step_name(step_key: str) -> str:
    """``frames`` -> ``frames``, ``grounding__grounding_model`` -> ``grounding_model`` (prefixed asset keys)."""
    return step_key.split(".")[-1].split("__")[-1]


class _ProgressHandler(logging.Handler):
    """Turns Dagster's event stream into one short line per step (and user progress messages)."""

    def __init__(self, label: str, out: Printer) -> None:
        super().__init__(logging.DEBUG)
        self.label, self.out = label, out

    def emit(self, record: logging.LogRecord) -> None:
        meta = record.__dict__.get("dagster_meta") or {}
        line = progress_line(self.label, meta.get("step_key") or "", meta.get("dagster_event"),
                             meta.get("orig_message", record.getMessage()), record.levelno)
        if line is not None:
            self.out(line)


def progress_line(label: str, step_key: str, event: DagsterEvent | None, message: str, level: int) -> str | None:
    """The progress line of one Dagster event or user log message (None for what is not shown)."""
    step = step_name(step_key)
    if event is None:
        return f"    {message}" if level >= logging.INFO and not message.startswith("Writing") else None
    kind = event.event_type_value
    if kind == "STEP_START":
        return f"  [{label}] {step} ..."
    if kind == "STEP_SUCCESS":
        return f"  [{label}] {step} done in {event.event_specific_data.duration_ms / 1000:.1f} s"
    if kind == "STEP_FAILURE":
        return f"  [{label}] {step} FAILED: {failure_reason(event)}"
    if kind == "STEP_SKIPPED":
        return f"  [{label}] {step} skipped (an upstream step failed)"
    return None


def failure_reason(event: DagsterEvent) -> str:
    """The underlying error of a failed step in one line: a ``Failure``'s description (bad input, already
    naming the video), else the innermost cause's message (``ValueError: ...``), not Dagster's wrapper."""
    data = event.step_failure_data
    if data.user_failure_data is not None and data.user_failure_data.description:
        return data.user_failure_data.description
    error = data.error
    while error is not None and error.cause is not None:
        error = error.cause
    if error is None:
        return "unknown error"
    lines = [ln for ln in error.message.strip().splitlines() if ln.strip()]
    return lines[-1] if lines else error.cls_name


def progress_logger(label: str, out: Printer) -> LoggerDefinition:
    @logger
    def progress(_init_context: InitLoggerContext) -> logging.Logger:
        lg = logging.Logger(f"howto3d.{label}")
        lg.addHandler(_ProgressHandler(label, out))
        lg.setLevel(logging.DEBUG)
        return lg

    return progress


@dataclass
class RunOutcome:
    label: str
    job: str
    success: bool
    seconds: float
    failures: dict[str, str] = field(default_factory=dict)  # step -> reason


def run_outcome(label: str, job_name: str, success: bool, events: list[DagsterEvent], seconds: float) -> RunOutcome:
    """What a finished run reports: each failed step's reason, or the run's own failure (an executor that
    could not start, a lost cluster) when no step failed."""
    failures = {step_name(ev.step_key): failure_reason(ev) for ev in events if ev.is_step_failure and ev.step_key}
    if not success and not failures:
        failed = [ev.message for ev in events if ev.event_type_value in ("PIPELINE_FAILURE", "RUN_FAILURE")]
        failures["run"] = (failed[-1] if failed and failed[-1] else "the run failed").splitlines()[0]
    return RunOutcome(label, job_name, success, seconds, failures)
