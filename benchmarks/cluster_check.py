"""A Ray cluster of two nodes on this machine, with an MLflow tracking server that alone opens the DB: run a
sweep on it (`RAY_ADDRESS`, `MLFLOW_TRACKING_URI`), run the same sweep locally, and compare the final AoI run
for run. Exit 0 when every run of the cluster sweep has the local run's final AoI to the last digit.

    python benchmarks/cluster_check.py [--sweep smoke] [--work DIR]

It starts `ray start --head --block` (1 CPU) and `ray start --address --block` (a second raylet, 1 CPU)
with a token of their own (Ray 2.60's clusters authenticate: RAY_AUTH_MODE=token, RAY_AUTH_TOKEN for the
nodes and the driver alike), and `mlflow server` over a SQLite file in DIR; at the end (also on failure)
it stops exactly those three by their process groups, never another Ray on the machine. It needs free
ports 6390 and 5090.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RAY_PORT, MLFLOW_PORT = 6390, 5090


def _bin(name: str) -> str:
    return str(Path(sys.executable).with_name(name))


def _run(argv: list[str], env: dict[str, str], log: Path) -> None:
    with open(log, "w") as out:
        done = subprocess.run(argv, env=env, stdout=out, stderr=subprocess.STDOUT, cwd=REPO)
    if done.returncode:
        sys.exit(f"{' '.join(argv[:4])} ...: exit {done.returncode}; see {log}")


def _final_aoi(uri: str, experiment: str) -> dict[str, float]:
    from mlflow import MlflowClient

    client = MlflowClient(uri)
    found = client.get_experiment_by_name(experiment)
    runs = client.search_runs([found.experiment_id], "attributes.status = 'FINISHED'") if found else []
    return {r.info.run_name: r.data.metrics["final_aoi"] for r in runs}


def _wait(url: str, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(url, timeout=2):
                return
        except OSError:
            time.sleep(0.5)
    sys.exit(f"{url}: no answer within {seconds:.0f} s")


def _nodes(env: dict[str, str]) -> int:
    """Alive nodes of the cluster at RAY_PORT, asked in a child process (the checker holds no Ray)."""
    probe = (f"import ray; ray.init(address='127.0.0.1:{RAY_PORT}', logging_level='ERROR'); "
             "print(sum(n['Alive'] for n in ray.nodes()))")
    done = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, timeout=60)
    return int(done.stdout.strip().splitlines()[-1]) if done.returncode == 0 and done.stdout.strip() else 0


def _wait_for_nodes(env: dict[str, str], count: int, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if _nodes(env) >= count:
            return
        time.sleep(2)
    sys.exit(f"the Ray cluster at port {RAY_PORT}: fewer than {count} nodes alive after {seconds:.0f} s")


def _wait_for_ray(env: dict[str, str], seconds: float) -> None:
    _wait_for_nodes(env, 1, seconds)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sweep", default="smoke")
    parser.add_argument("--work", help="folder for both results folders and the logs (default: a new one)")
    args = parser.parse_args(argv)
    work = Path(args.work or tempfile.mkdtemp(prefix="apdt-cluster-")).resolve()
    work.mkdir(parents=True, exist_ok=True)
    unset = ("RAY_ADDRESS", "MLFLOW_TRACKING_URI", "APDT_RESULTS")
    base = {k: v for k, v in os.environ.items() if k not in unset}
    base.update(RAY_USAGE_STATS_ENABLED="0", PYTHONPATH=str(REPO))
    base.update(RAY_AUTH_MODE="token", RAY_AUTH_TOKEN=secrets.token_hex(32))
    ray = _bin("ray")
    started: list[subprocess.Popen] = []
    logs = [open(work / name, "w") for name in ("ray-head.log", "ray-worker.log", "mlflow.log")]  # noqa: SIM115

    def start(argv: list[str], log) -> None:
        started.append(subprocess.Popen(argv, env=base, stdout=log, stderr=subprocess.STDOUT, cwd=REPO,
                                        start_new_session=True))

    began = time.perf_counter()
    try:
        start([ray, "start", "--head", f"--port={RAY_PORT}", "--num-cpus=1", "--include-dashboard=false",
               f"--temp-dir={work / 'ray'}", "--block"], logs[0])
        _wait_for_ray(base, 120)
        start([ray, "start", f"--address=127.0.0.1:{RAY_PORT}", "--num-cpus=1", "--block"], logs[1])
        _wait_for_nodes(base, 2, 120)
        start([_bin("mlflow"), "server", "--backend-store-uri", f"sqlite:///{work / 'server.db'}",
               "--artifacts-destination", str(work / "server-artifacts"), "--host", "127.0.0.1",
               "--port", str(MLFLOW_PORT)], logs[2])
        _wait(f"http://127.0.0.1:{MLFLOW_PORT}/health", 120)
        cluster_uri = f"http://127.0.0.1:{MLFLOW_PORT}"
        cluster_env = {**base, "RAY_ADDRESS": f"127.0.0.1:{RAY_PORT}", "MLFLOW_TRACKING_URI": cluster_uri}
        apdt = [sys.executable, "-m", "apdt_bench.cli"]
        _run([*apdt, "--results", str(work / "cluster"), "sweep", args.sweep], cluster_env,
             work / "cluster.log")
        clustered = time.perf_counter() - began
        local_env = {k: v for k, v in base.items() if not k.startswith("RAY_AUTH")}
        _run([*apdt, "--results", str(work / "local"), "sweep", args.sweep], local_env, work / "local.log")
        from sweeps.spec import load

        experiment = load(args.sweep).experiment
        remote = _final_aoi(cluster_uri, experiment)
        local = _final_aoi(f"sqlite:///{work / 'local' / 'mlflow.db'}", experiment)
    finally:
        for process in reversed(started):  # `ray start --block` stops its node's processes on SIGTERM
            with contextlib.suppress(ProcessLookupError):
                os.killpg(process.pid, signal.SIGTERM)
            try:
                process.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGKILL)
        for log in logs:
            log.close()
    differ = sorted(name for name in local if remote.get(name) != local[name])
    print(f"{args.sweep}: {len(remote)} runs on a 2-node Ray cluster with a tracking server "
          f"({clustered:.0f} s with the cluster's start), {len(local)} locally; logs in {work}")
    for name in differ:
        print(f"  {name}: cluster {remote.get(name)!r}, local {local[name]!r}")
    if differ or not local or set(remote) != set(local):
        print(f"FAILED: {len(differ)} runs differ, {len(set(remote) ^ set(local))} in one folder only")
        return 1
    print("OK: every run's final AoI equal to the last digit")
    if not args.work:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
