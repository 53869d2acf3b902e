"""Compounding studies from Python: a study of three inputs (PLUS's spine recording, a sequence generated
from it and a corrupt file) times four settings on a Dask LocalCluster of two workers gives the same rows and the same
volumes, byte for byte, as the local runner and as `marus compound` per job; a worker killed during the
study still leaves every job done; the corrupt input gives its error rows and the others finish."""

import math
import os
import pathlib
import shutil
import signal
import subprocess

import pytest

# dask[distributed], pandas and pyarrow come with scripts/setup.sh; without them this fails to import.
from dask.distributed import Client, LocalCluster

import marus
import marus.study

NN_MEAN = "config/PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MEAN.xml"


def make_study(folder: pathlib.Path, plus_dir: pathlib.Path, output: str, spacings=(1.0, 2.0)) -> pathlib.Path:
    folder.mkdir(parents=True, exist_ok=True)
    spine = (plus_dir / "SpinePhantomFreehand.igs.mha").read_bytes()
    (folder / "spine.igs.mha").write_bytes(spine)
    # A generated sequence: the same recording with the tracker lost on every odd frame (those frames are
    # not compounded, so its volumes differ from the spine's).
    generated = spine
    for frame in range(1, 21, 2):
        field = f"Seq_Frame{frame:04d}_ProbeToTrackerTransformStatus = OK".encode()
        assert field in generated
        generated = generated.replace(field, field[:-2] + b"INVALID", 1)
    (folder / "spine_odd.igs.mha").write_bytes(generated)
    (folder / "broken.igs.mha").write_text("ObjectType = Image\nNDims = 3\nDimSize = 4 4\n")
    shutil.copy(plus_dir / NN_MEAN, folder / "config.xml")
    study = folder / f"{output}.toml"
    study.write_text(
        f'output = "{output}"\n'
        '[[input]]\npaths = ["*.igs.mha"]\nconfig = "config.xml"\n'
        f'[settings]\nmethod = ["pnn", "linear"]\nspacing_mm = {list(spacings)}\nbackend = ["cpu"]\n'
        '[reference_setting]\nmethod = "pnn"\nspacing_mm = 1.0\nbackend = "cpu"\n'
    )
    return study


def figures(row: dict) -> tuple:
    """The row's identity and figures, a missing figure (NaN in the table) as None."""
    keys = ("input", "setting", "key", "status", "dims", "coverage", "mae", "rmse", "within_2", "within_2_all")
    return tuple(None if isinstance(row[k], float) and math.isnan(row[k]) else row[k] for k in keys)


@pytest.fixture(scope="module")
def client():
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with Client(cluster) as client:
            yield client


def test_a_study_on_dask_matches_the_local_runner_and_marus_compound(tmp_path, plus_dir, marus_cli, client):
    on_dask = marus.study.run(make_study(tmp_path, plus_dir, "dask"), client=client)
    local = marus.study.run(make_study(tmp_path, plus_dir, "local"), workers=2)
    dask_rows = on_dask.to_dict("records")
    local_rows = local.to_dict("records")
    assert len(dask_rows) == 12
    assert [figures(r) for r in dask_rows] == [figures(r) for r in local_rows]
    done = [r for r in dask_rows if r["status"] == "done"]
    failed = [r for r in dask_rows if r["status"] == "error"]
    assert (len(done), len(failed)) == (8, 4)
    assert all(r["input"] == "broken" and "broken.igs.mha" in r["error"] for r in failed)
    for row, other in zip(dask_rows, local_rows):
        if row["status"] != "done":
            continue
        a = (tmp_path / "dask" / row["volume"]).read_bytes()
        assert a == (tmp_path / "local" / other["volume"]).read_bytes(), row["setting"]
        cli_out = tmp_path / f"cli-{row['input']}-{row['setting']}.mha"
        subprocess.run(
            [str(marus_cli), "compound", "--input", row["input_path"], "--config", str(tmp_path / "config.xml"),
             "--method", row["method"], "--spacing", str(row["spacing_mm"]), "--backend", "cpu",
             "--output", str(cli_out)],
            check=True, capture_output=True,
        )
        assert a == cli_out.read_bytes(), f"{row['input']} {row['setting']}: not marus compound's volume"
    by_input = {(r["input"], r["setting"]): r for r in done}
    for (name, setting), row in by_input.items():
        if name == "spine_odd":
            spine = by_input[("spine", setting)]
            assert row["frames_compounded"] < spine["frames_compounded"], setting
            assert (tmp_path / "dask" / row["volume"]).read_bytes() != (tmp_path / "dask" / spine["volume"]).read_bytes()
    assert (tmp_path / "dask" / "results.csv").read_text().count("\n") == 13
    assert (tmp_path / "dask" / "results.parquet").is_file()

    # A rerun finds everything done but the corrupt input's jobs, which it tries again.
    seen = []
    marus.study.run(tmp_path / "dask.toml", client=client, progress=lambda row, before: seen.append(before))
    assert seen.count(True) == 8 and seen.count(False) == 4


def test_a_worker_killed_during_the_study_leaves_every_job_done(tmp_path, plus_dir, client):
    study = make_study(tmp_path, plus_dir, "killed", spacings=(0.5, 1.0, 2.0))
    pids = list(client.run(os.getpid).values())
    killed = []

    def kill_one_on_the_first_row(row, before):
        if not killed:
            os.kill(pids[0], signal.SIGKILL)
            killed.append(len([r for r in kill_rows if r]))
        kill_rows.append(row)

    kill_rows = []
    table = marus.study.run(study, client=client, progress=kill_one_on_the_first_row)
    rows = table.to_dict("records")
    assert killed, "a worker was killed"
    assert len(rows) == 18
    assert sum(r["status"] == "done" for r in rows) == 12
    assert sum(r["status"] == "error" for r in rows) == 6
    # No partial volume is left where a done one should be: every done row's volume reads back.
    for row in rows:
        if row["status"] == "done":
            assert marus.read_volume(str(tmp_path / "killed" / row["volume"])).shape
