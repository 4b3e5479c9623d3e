"""The worker's bridge to the engine, in process: training through the engine's typed `run_training`, engine
errors worded for the API."""

from __future__ import annotations

from pathlib import Path

import pytest

from mate_engine.errors import InputError
from service.jobs import ArtifactStore, Jobs, Submission
from service.jobs.sqlite_store import SqliteJobStore
from service.schemas import ExtractionSpec, ResolvedOptions, Stage, TrainingSpec
from service.settings import Settings
from service.worker import engine
from service.worker.progress import ProgressReporter, overall_fraction


def test_training_spec_refused_by_mate_train_is_an_input_error(tmp_path: Path) -> None:
    spec = TrainingSpec(target="diffusion", preset="enormous", data=str(tmp_path), out=str(tmp_path / "run"))
    with pytest.raises(InputError) as refused:
        engine.train(spec, Settings())
    assert "enormous" in str(refused.value)
    assert not (tmp_path / "run").exists()


def test_engine_errors_reach_the_job_in_the_apis_words() -> None:
    worded = engine.api_worded(InputError("`rectify` quad needs `quad` X1,Y1,...,X4,Y4", field="rectify"))
    assert worded.field == "options.rectify" and worded.message == "options.rectify quad needs quad X1,Y1,...,X4,Y4"
    assert engine.api_worded(InputError("is empty", field="mask")).field == "mask"


def test_the_bridge_calls_the_engine_not_the_cli() -> None:
    import inspect

    source = inspect.getsource(engine)
    assert "mate_engine.cli" not in source and "inspect.signature" not in source


def test_overall_fraction_runs_forward_through_the_stages() -> None:
    points = [overall_fraction(Stage.rectifying, 0, 1), overall_fraction(Stage.encoding, 1, 1),
              overall_fraction(Stage.sampling, 5, 10), overall_fraction(Stage.sampling, 10, 10),
              overall_fraction(Stage.decoding, 1, 1), overall_fraction(Stage.packaging, 1, 1)]  # fmt: skip
    assert points == sorted(points) and points[0] == 0.0 and points[-1] == pytest.approx(1.0)


def test_progress_is_throttled_but_every_stage_change_is_written(tmp_path: Path) -> None:
    jobs = Jobs(SqliteJobStore(tmp_path / "jobs.sqlite3"), ArtifactStore(tmp_path / "a"), 60, 3)
    spec = ExtractionSpec(image="image.png", image_sha256="0" * 64, options=ResolvedOptions(size=64, steps=2))
    record, _ = jobs.submit(Submission(owner="", spec=spec, files={"image.png": b"x"}, region="none"), 10)
    jobs.begin(record.id)
    reporter = ProgressReporter(jobs, record.id, interval_s=60.0)
    reporter("rectifying", 0, 1)
    for step in range(100):
        reporter("sampling", step, 100)
        stored = jobs.store.get(record.id)
        assert stored is not None and stored.stage == "sampling" and stored.step == 0  # only the first was written
    reporter("decoding", 0, 1)
    stored = jobs.store.get(record.id)
    assert stored is not None and stored.stage == "decoding"
    assert stored.fraction == pytest.approx(overall_fraction(Stage.decoding, 0, 1), abs=1e-3)
    durations = reporter.finish()
    assert set(durations) == {"rectifying", "sampling", "decoding"}
    assert jobs.store.stage_stats()["sampling"].count == 1
