"""Fits on Dask workers (brdffit._distributed): a local cluster of two worker processes on
127.0.0.1 gives exactly the single-process results of files, in input order; a worker killed
in the middle of a run loses no item and duplicates none; bad input at the command line exits
2; a texel batch cut in chunks over workers, or split over two (forced) CPU devices, gives
the one-batch results to round-off."""

import concurrent.futures
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

import brdffit as bf
from tests.helpers import EXACT, REPO

distributed = pytest.importorskip("distributed")

from brdffit._cli import app  # noqa: E402
from brdffit._distributed import cluster as dcluster  # noqa: E402

MODEL = "phong"  # one small model: one fit program compiled per process
N_FILES = 4
N_SAMPLES = 96
# The options the command line gives a small file (``file_fit_options``: starts on all its
# samples), so that the CLI test reuses the programs the workers compiled for the API test.
OPTIONS = {"subsample": N_SAMPLES}
runner = CliRunner()


def close_result(a, b) -> bool:
    """Two batch results agree to round-off: parameters and cost within ``EXACT`` relative.
    (An item of fit_many may land in another vectorised lane when its batch is cut in
    chunks, and a lane's arithmetic can differ in the last bit.)"""
    pairs = [(a.cost, b.cost)] + [(a.params[k], b.params[k]) for k in b.params]
    return a.params.keys() == b.params.keys() and all(
        np.allclose(x, y, rtol=EXACT, atol=0.0) for x, y in pairs)


def same_result(a, b) -> bool:
    """Two FitResults agree exactly in everything the fit computes (not in wall time)."""
    return (a.model_name == b.model_name and a.params == b.params and a.stderr == b.stderr
            and a.cost == b.cost and a.n_steps == b.n_steps and a.message == b.message
            and np.array_equal(a.covariance, b.covariance)
            and np.array_equal(a.residuals, b.residuals, equal_nan=True)
            and a.warnings == b.warnings)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """``N_FILES`` small simulated Phong sessions (CSV) and their single-process fits (the
    first compiles; in the first test it runs while the workers compile)."""
    root = tmp_path_factory.mktemp("db")
    paths = []
    for s in range(N_FILES):
        truth = bf.make_model(MODEL, kd=0.2 + 0.05 * s, ks=0.3, n=15.0 + 3 * s)
        m = bf.simulate(truth, bf.random_pairs(N_SAMPLES, seed=s), bf.Gonioreflectometer(),
                        seed=s)
        p = root / f"session-{s}.csv"
        bf.write_measurement(p, m)
        paths.append(p)
    return paths, Reference(paths)


class Reference:
    """The single-process fits of ``paths``, computed on first use."""

    def __init__(self, paths):
        self.paths, self.results = paths, None

    def __getitem__(self, i):
        if self.results is None:
            self.results = [bf.fit(bf.read_measurement(p), MODEL, **OPTIONS)
                            for p in self.paths]
        return self.results[i]

    def __len__(self):
        return len(self.paths)

    def __iter__(self):
        return (self[i] for i in range(len(self)))


class KillSecondTask(distributed.WorkerPlugin):
    """Kills the first worker process that starts its second brdffit task (after a finished
    one), once per run: ``marker`` is created atomically by the worker that dies."""

    def __init__(self, marker: str):
        self.marker = marker
        self.started = 0

    def transition(self, key, start, finish, **kwargs):
        if finish != "executing" or "brdffit-" not in str(key):
            return
        self.started += 1
        if self.started == 2:
            try:
                os.close(os.open(self.marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
            except FileExistsError:
                return
            os._exit(1)


@pytest.fixture(scope="module")
def client():
    """The embedded local cluster (two worker processes on 127.0.0.1), shared by the tests."""
    with dcluster.client_for(2, None) as c:
        yield c


def test_two_workers_give_the_single_process_results_and_survive_a_killed_worker(
        files, client, tmp_path):
    paths, ref = files
    marker = tmp_path / "killed"
    client.register_plugin(KillSecondTask(str(marker)), name="kill-second-task")
    try:
        with concurrent.futures.ThreadPoolExecutor(1) as pool:
            running = pool.submit(bf.fit_files, paths, MODEL, scheduler=client, chunk_size=1,
                                  **OPTIONS)
            ref[0]  # the reference fits compile here while the workers compile
            got = running.result()
    finally:
        client.unregister_worker_plugin("kill-second-task")
    assert marker.exists(), "no worker was killed: the test did not test recovery"
    assert len(got) == len(paths)
    for i, (a, b) in enumerate(zip(got, ref, strict=True)):
        assert same_result(a, b), f"item {i} differs from the single-process fit"
    assert got[0].model == ref[0].model  # the model is rebuilt from the parameters


def test_bad_files_are_reported_in_place(files, client, tmp_path):
    paths, ref = files
    bad = tmp_path / "broken.csv"
    bad.write_text("theta_i,phi_i\n1,2\n")
    got = bf.fit_files([paths[0], bad], MODEL, scheduler=client, on_error="return", **OPTIONS)
    assert same_result(got[0], ref[0])
    assert isinstance(got[1], ValueError) and "broken.csv" in str(got[1])
    with pytest.raises(ValueError, match="broken.csv"):
        bf.fit_files([bad], MODEL, scheduler=client)


def test_cli_batch_on_the_scheduler_writes_the_single_process_results(files, client,
                                                                      tmp_path):
    paths, ref = files
    folder = paths[0].parent
    res = runner.invoke(app, ["fit", str(folder), "--model", MODEL, "--json", "--scheduler",
                              client.scheduler.address])
    assert res.exit_code == 0, res.output
    records = {pathlib_name(r["file"]): r for r in json.loads(res.stdout)}
    for p, r in zip(paths, ref, strict=True):
        assert records[p.name]["params"] == r.params


def pathlib_name(path: str) -> str:
    return os.path.basename(path)


@pytest.mark.parametrize("args, message", [
    (["--workers", "0"], "--workers must be at least 1"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "leave --workers out"),
    (["--scheduler", "tcp://127.0.0.1:1"], "cannot reach the Dask scheduler"),
])
def test_cli_bad_distribution_options_exit_2(files, monkeypatch, args, message):
    monkeypatch.setattr(dcluster, "CONNECT_TIMEOUT_S", 0.5)
    res = runner.invoke(app, ["fit", str(files[0][0].parent), "--model", MODEL, *args])
    assert res.exit_code == 2, res.output
    assert message in " ".join(res.output.split())
    assert "Traceback" not in res.output


@pytest.mark.slow
def test_texel_chunks_give_the_one_batch_results(client):
    rng = np.random.default_rng(3)
    base = bf.simulate(bf.make_model(MODEL, kd=0.3, ks=0.2, n=20.0),
                       bf.random_pairs(48, seed=7), bf.Gonioreflectometer(), seed=0)
    values = base.values[None] * (1 + 0.02 * rng.standard_normal((7, *base.values.shape)))
    values = np.abs(values)
    got = bf.fit_many_distributed(base, MODEL, values=values, scheduler=client, chunk_size=3)
    ref = bf.fit_many(base, MODEL, values=values)
    assert len(got) == 7
    for i, (a, b) in enumerate(zip(got, ref, strict=True)):
        assert close_result(a, b), f"texel {i} differs from the one-batch fit"


DEVICES_SCRIPT = """
import numpy as np, jax, brdffit as bf
assert len(jax.devices()) == 2, jax.devices()
rng = np.random.default_rng(3)
base = bf.simulate(bf.make_model("phong", kd=0.3, ks=0.2, n=20.0), bf.random_pairs(48, seed=7),
                   bf.Gonioreflectometer(), seed=0)
values = np.abs(base.values[None] * (1 + 0.02 * rng.standard_normal((6, *base.values.shape))))
ref = bf.fit_many(base, "phong", values=values)
got = bf.fit_many_devices(base, "phong", values=values)
assert len(got) == 6
for a, b in zip(got, ref):  # to round-off (see close_result)
    for k in b.params:
        assert np.allclose(a.params[k], b.params[k], rtol=1e-12, atol=0.0), (k, a, b)
    assert np.allclose(a.cost, b.cost, rtol=1e-12, atol=0.0)
print("ok")
"""


@pytest.mark.slow
def test_two_forced_cpu_devices_give_the_one_device_results():
    flags = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    res = subprocess.run([sys.executable, "-c", DEVICES_SCRIPT], cwd=REPO, capture_output=True,
                         text=True, timeout=300, env=dict(os.environ, XLA_FLAGS=flags.strip()))
    assert res.returncode == 0 and "ok" in res.stdout, res.stderr[-3000:]


@pytest.mark.slow
def test_cli_embedded_cluster(files, tmp_path):
    paths, ref = files
    out = tmp_path / "fits"
    res = runner.invoke(app, ["fit", str(paths[0].parent / "*.csv"), "--model", MODEL,
                              "--workers", "2", "-o", str(out)])
    assert res.exit_code == 0, res.output
    for p, r in zip(paths, ref, strict=True):
        data = json.loads((out / f"{p.stem}.{MODEL}.json").read_text())
        assert data["params"] == r.params


def test_bad_arguments_fail_before_any_cluster_starts(files):
    paths = files[0]
    for kwargs, message in [({"workers": 0}, "workers must be a whole number ≥ 1"),
                            ({"workers": 2, "scheduler": "tcp://127.0.0.1:1"},
                             "leave workers out"),
                            ({"retries": -1}, "retries must be"),
                            ({"on_error": "ignore"}, "on_error must be"),
                            ({"subsampel": 10}, "unknown fit option 'subsampel'")]:
        with pytest.raises(ValueError, match=message):
            bf.fit_files(paths, MODEL, **kwargs)
    with pytest.raises(ValueError, match="unknown model"):
        bf.fit_files(paths, "no-such-model")
    assert bf.fit_files([], MODEL) == []
    assert dcluster.chunks(list(range(10)), 2, None) == [[0, 1], [2, 3], [4, 5], [6, 7],
                                                         [8, 9]]
    assert dcluster.chunks(list(range(5)), 1, 4) == [[0, 1, 2, 3], [4]]
