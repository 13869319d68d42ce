"""The Ray executor: same bytes as local, retries, failures, progress; on a real local cluster."""

from __future__ import annotations

import json
import sys
from functools import partial
from pathlib import Path

import pytest

from gsf_data.errors import DatasetError
from gsf_data.jobs.job_output import claim_output
from gsf_data.jobs.shard_jobs import Executor, ShardJobError, run_shard_jobs
from gsf_data.jobs.writing_job import recording_results
from gsf_data.lidar.ld_job import simulate_lidar
from gsf_data.lidar.ld_simulation import LdSpec
from gsf_data.sim.synth_job import (
    COMMAND,
    SynthSpec,
    recorded_spec,
    sensor_info,
    synth_shard,
    synthesize,
    write_log,
)
from gsf_data.store.finalize import finalize
from gsf_data.store.manifest import Manifest
from gsf_data.store.shard import committed_shard, shard_name
from gsf_data.visibility.visibility_job import run_visibility

ray = pytest.importorskip("ray", reason="Ray is the optional extra gsf[ray]")

SPEC = SynthSpec(logs=2, frames=2, rig="panoramic", seed=4, image_width=48, image_height=27)
RAY = Executor(kind="ray", retries=2)


@pytest.fixture(scope="module")
def cluster():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    # the flaky jobs below live in this test module, which Ray's workers cannot import
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def local_synth(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("scale") / "local"
    synthesize(out, SPEC, workers=1, progress=False)
    return out


def comparable(root: Path) -> dict:
    """The manifest without the fields that name the executor or the time of the run."""
    data = json.loads((root / "manifest.json").read_text())
    data["provenance"].pop("executor")
    data["provenance"].pop("created_at", None)
    data["parent"] = None if data["parent"] is None else Path(data["parent"]).name
    return data


def hashes(root: Path) -> dict[str, str]:
    return {f.path: f.sha256 for f in Manifest.load(root).files()}


def test_ray_synth_is_byte_identical_to_local(cluster, local_synth: Path, tmp_path: Path) -> None:
    out = tmp_path / "ray"
    manifest = synthesize(out, SPEC, executor=RAY, progress=False)
    assert manifest.provenance["executor"]["kind"] == "ray"
    assert hashes(out) == hashes(local_synth)
    assert comparable(out) == comparable(local_synth)


def test_ray_simulate_lidar_and_visibility_match_local(
    cluster, local_synth: Path, tmp_path: Path
) -> None:
    for executor, name in ((Executor(workers=2), "local"), (RAY, "ray")):
        simulate_lidar(
            local_synth, tmp_path / f"ld_{name}", LdSpec(seed=1), executor=executor, progress=False
        )
        run_visibility(local_synth, tmp_path / f"vis_{name}", executor=executor, progress=False)
    for job in ("ld", "vis"):
        assert hashes(tmp_path / f"{job}_ray") == hashes(tmp_path / f"{job}_local")
        assert comparable(tmp_path / f"{job}_ray") == comparable(tmp_path / f"{job}_local")


def fail_first_attempt(markers: Path, root: Path, spec: SynthSpec, index: int) -> object:
    """write_log that dies half-way through its first attempt at log 1 (a lost node)."""
    marker = markers / f"attempt-{index}"
    if index == 1 and not marker.exists():
        marker.touch()
        write_log(root, spec, index)  # the shard's files land...
        (root / "_staging" / "commits" / f"{shard_name(index)}.json").unlink()  # ...uncommitted
        raise RuntimeError("node lost")
    return write_log(root, spec, index)


def always_fail(index: int) -> None:
    raise RuntimeError(f"disk full while writing log {index}")


def test_a_failed_task_is_retried_and_the_bytes_are_the_same(
    cluster, local_synth: Path, tmp_path: Path
) -> None:
    out, markers = tmp_path / "retried", tmp_path / "markers"
    markers.mkdir()
    job = partial(fail_first_attempt, markers, out, SPEC)
    run_shard_jobs(job, [0, 1], executor=RAY, progress=False)
    assert (markers / "attempt-1").exists()  # it did fail once
    finalize(
        out,
        [shard_name(0), shard_name(1)],
        sensors=sensor_info(SPEC),
        provenance={"command": "gsf-data synth", "spec": {}},
    )
    assert hashes(out) == hashes(local_synth)


def test_a_task_that_keeps_failing_fails_the_job_naming_its_log(cluster, tmp_path: Path) -> None:
    with pytest.raises(ShardJobError, match=r"log-7: failed after 1 retries: .*disk full"):
        run_shard_jobs(
            always_fail,
            [7],
            executor=Executor(kind="ray", retries=1),
            names=lambda i: f"log-{i}",
            progress=False,
        )
    assert committed_shard(tmp_path, shard_name(7)) is None


def test_interrupted_ray_job_resumes_from_committed_shards(
    cluster, local_synth: Path, tmp_path: Path
) -> None:
    out = tmp_path / "resumed"
    # a driver that claimed the output, committed log 0 on the cluster (its job recorded its
    # result, as synthesize's jobs do), then died
    claim_output(out, COMMAND, recorded_spec(SPEC))
    names = [shard_name(i) for i in range(SPEC.logs)]
    job = recording_results(out, names, partial(synth_shard, out, SPEC))
    run_shard_jobs(job, [0], executor=RAY, progress=False)
    first = (out / "frames" / "part-00000.parquet").stat().st_mtime_ns
    synthesize(out, SPEC, executor=RAY, progress=False)
    assert (out / "frames" / "part-00000.parquet").stat().st_mtime_ns == first  # not redone
    assert hashes(out) == hashes(local_synth)


def test_missing_ray_says_how_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    with pytest.raises(DatasetError, match=r"pip install 'gsf\[ray\]'"):
        run_shard_jobs(always_fail, [0], executor=RAY, progress=False)


def test_ray_convert_matches_local(cluster, tmp_path: Path) -> None:
    from real_data import real_file

    from gsf_data.convert.convert_job import convert
    from gsf_data.convert.input_plan import plan_inputs

    inputs = [
        real_file("mcap/sick_rms_lms_ros2.mcap"),
        real_file("ros1/sick_rms_lms_pointcloud2.bag"),
    ]
    convert(plan_inputs(inputs, None, None), tmp_path / "local", progress=False)
    convert(plan_inputs(inputs, None, None), tmp_path / "ray", executor=RAY, progress=False)
    assert hashes(tmp_path / "ray") == hashes(tmp_path / "local")
    assert comparable(tmp_path / "ray") == comparable(tmp_path / "local")
