"""``slicemap batch`` on Dask: an embedded LocalCluster of 2 workers and a real ``dask scheduler``
with two ``dask worker`` processes on 127.0.0.1 (free ports, stopped at the end).

The oracle is a serial run: one ``slicemap voxelize a b c ... -o ref/`` process over the same
scenes (one GL context, one scene after the other); every batch output must equal it byte for
byte. Sources, manifests and the resume rule are checked without a cluster."""
from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Iterator

import pytest

from slicemap_cli.batch import sources
from slicemap_cli.errors import OptionError

REPO = Path(__file__).resolve().parents[1]
DASK = Path(sys.executable).parent / "dask"
ENV = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")
RES = ["-r", "32", "-f", "binvox"]


def slicemap(*args: Any, timeout: float = 180, **kw: Any) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "slicemap_cli.cli.main", *map(str, args)], env=ENV,
                          capture_output=True, text=True, timeout=timeout, **kw)


def rows(out: Path) -> dict[str, dict[str, Any]]:
    return {r["output"]: r for r in map(json.loads, (out / "manifest.jsonl").read_text().splitlines())}


def no_temporaries(folder: Path) -> bool:
    return not [p for p in folder.rglob("*.tmp")]


@pytest.fixture(scope="module")
def library(tmp_path_factory) -> dict[str, Any]:
    """Tiny scenes in every scene format, in subfolders, each stem unique; the serial outputs."""
    trimesh = pytest.importorskip("trimesh")
    root = tmp_path_factory.mktemp("lib")
    assets = []
    shapes = [trimesh.creation.icosphere(subdivisions=1), trimesh.creation.box(extents=(1, 2, 0.5)),
              trimesh.creation.cylinder(radius=0.5, height=2, sections=12),
              trimesh.creation.annulus(r_min=0.3, r_max=0.6, height=0.4, sections=10)]
    kinds = ["stl", "ascii.stl", "off", "obj", "ply", "glb"]
    for i in range(12):
        mesh = shapes[i % len(shapes)].copy()
        mesh.apply_translation((i * 0.1, 0, 0))
        kind = kinds[i % len(kinds)]
        folder = root / ("a" if i % 2 else "b/c")
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"m{i:02d}.{kind.split('.')[-1]}"
        if kind == "ascii.stl":
            path.write_text(trimesh.exchange.stl.export_stl_ascii(mesh))
        else:
            mesh.export(path)
        assets.append(path)
    ref = root.parent / (root.name + "-ref")
    done = slicemap("-q", "voxelize", *assets, "-o", str(ref) + "/", *RES)
    assert done.returncode == 0, done.stderr
    bad = root.parent / (root.name + "-bad")
    bad.mkdir()
    (bad / "garbage.stl").write_bytes(b"not an stl at all")
    (bad / "cut.off").write_text("OFF\n8 12 0\n0 0 0\n")
    return {"root": root, "assets": assets, "ref": ref, "bad": bad}


def same_as_serial(out: Path, library: dict[str, Any], base: Path | None = None) -> None:
    base = base or library["root"]
    for asset in library["assets"]:
        made = out / asset.relative_to(base).with_suffix(".binvox")
        assert made.read_bytes() == (library["ref"] / (asset.stem + ".binvox")).read_bytes(), made


@pytest.mark.slow
def test_local_cluster_matches_serial_fails_only_bad_files_and_reruns_as_a_no_op(library, tmp_path) -> None:
    out = tmp_path / "out"
    done = slicemap("batch", library["root"], library["bad"], "-o", out, *RES, "--workers", "2",
                    "--table", tmp_path / "results.csv", "--json")
    assert done.returncode == 1, done.stderr  # the two malformed files
    summary = json.loads(done.stdout)
    assert (summary["assets"], summary["done"], summary["failed"], summary["workers"]) == (14, 12, 2, 2)
    same_as_serial(out, library)
    table = rows(out)
    failed = {k: r for k, r in table.items() if r["status"] != "ok"}
    assert set(failed) == {"garbage.binvox", "cut.binvox"}
    assert all("\n" not in r["error"] and "malformed" in r["error"] for r in failed.values())
    assert len({r["worker"] for r in table.values()}) == 2  # both workers took assets
    ok = table["a/m01.binvox"]
    assert ok["grid"] == f"{ok['width']}x{ok['height']}x{ok['slices']}" and ok["voxels_set"] > 0
    assert ok["watertight"] is True and ok["output_bytes"] == (out / "a/m01.binvox").stat().st_size
    assert {"hash", "load", "write", "total"} <= set(ok["seconds"])
    with open(tmp_path / "results.csv") as f:
        assert sorted(r["output"] for r in csv.DictReader(f)) == sorted(table)
    pq = pytest.importorskip("pyarrow.parquet")
    assert sorted(pq.read_table(tmp_path / "results.parquet").column("output").to_pylist()) == sorted(table)
    assert no_temporaries(out)

    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*.binvox")}
    again = slicemap("batch", library["root"], library["bad"], "-o", out, *RES, "--json")
    summary = json.loads(again.stdout)
    assert (summary["done"], summary["skipped"], summary["workers"]) == (0, 12, 0)  # no cluster started
    assert stamps == {p: p.stat().st_mtime_ns for p in out.rglob("*.binvox")}
    assert len((out / "manifest.jsonl").read_text().splitlines()) == 14


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listening_addresses(pids: list[int]) -> set[str]:
    import psutil

    found = set()
    for pid in pids:
        for proc in [psutil.Process(pid), *psutil.Process(pid).children(recursive=True)]:
            found |= {c.laddr.ip for c in proc.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN}
    return found


@pytest.fixture
def dask_cluster(tmp_path) -> Iterator[dict[str, Any]]:
    """``dask scheduler`` + two ``dask worker --no-nanny`` on 127.0.0.1, free ports, the dashboards
    on 127.0.0.1 too (``--no-dashboard`` still opens one on 0.0.0.0 in distributed 2026.11)."""
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    log = open(tmp_path / "dask.log", "w")
    env = dict(ENV, DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES="1", DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION="1.0")
    procs = [subprocess.Popen([DASK, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--dashboard-address", "127.0.0.1:0"],
                              env=env, stdout=log, stderr=log)]
    try:
        for i in range(2):
            procs.append(subprocess.Popen(
                [DASK, "worker", address, "--nthreads", "1", "--no-nanny", "--host", "127.0.0.1",
                 "--dashboard-address", "127.0.0.1:0",
                 "--name", f"w{i}"], env=ENV, stdout=log, stderr=log, cwd=tmp_path))
        from distributed import Client

        with Client(address, timeout="30s") as client:
            client.wait_for_workers(2, timeout=60)
        yield {"address": address, "procs": procs}
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.terminate()
        deadline = time.monotonic() + 3
        for proc in procs:
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        log.close()


def test_a_result_lost_with_its_worker_is_waited_for_again() -> None:
    """wait() hands back a finished future; if its worker dies before the row is fetched, the
    future turns "lost" (the scheduler computes it again): that is no outcome yet, not a failure
    with no exception ("NoneType: None", which a killed worker once gave)."""
    from types import SimpleNamespace

    from slicemap_cli.batch import engine

    ended = [s for s in ("finished", "error", "cancelled", "lost", "pending")
             if engine._settled(SimpleNamespace(status=s))]
    assert ended == ["finished", "error", "cancelled"]


@pytest.mark.slow
def test_external_cluster_option_change_and_a_killed_worker(library, dask_cluster, tmp_path) -> None:
    procs = dask_cluster["procs"]
    assert listening_addresses([p.pid for p in procs]) == {"127.0.0.1"}
    root = library["root"]
    manifest = root / "list.csv"
    names = [a.relative_to(root).as_posix() for a in library["assets"]]
    manifest.write_text("path,resolution\n" + "".join(f"{n},\n" for n in names))
    out = tmp_path / "out"
    first = slicemap("batch", manifest, "-o", out, *RES, "--scheduler", dask_cluster["address"])
    assert first.returncode == 0, first.stderr
    same_as_serial(out, library)

    # one row's resolution changes: that row, and only that row, is redone
    manifest.write_text("path,resolution\n" + "".join(f"{n},{40 if i == 3 else ''}\n" for i, n in enumerate(names)))
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*.binvox")}
    second = slicemap("batch", manifest, "-o", out, *RES, "--scheduler", dask_cluster["address"], "--json")
    assert json.loads(second.stdout)["done"] == 1, second.stderr
    changed = out / Path(names[3]).with_suffix(".binvox")
    assert {p for p, t in stamps.items() if p.stat().st_mtime_ns != t} == {changed}
    row = rows(out)[Path(names[3]).with_suffix(".binvox").as_posix()]
    assert row["options"]["resolution"] == 40 and max(row["width"], row["height"]) == 40
    assert sum(not r["skipped"] for r in rows(out).values()) == 1

    # --force everything at 32 again, and kill a worker once the first asset is done
    manifest.write_text("path\n" + "".join(f"{n}\n" for n in names * 1))
    run = subprocess.Popen([sys.executable, "-m", "slicemap_cli.cli.main", "batch", str(manifest), "-o", str(out),
                            *RES, "--force", "--scheduler", dask_cluster["address"], "--json"],
                           env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines_before = len((out / "manifest.jsonl").read_text().splitlines())
    deadline = time.monotonic() + 60
    while len((out / "manifest.jsonl").read_text().splitlines()) == lines_before and time.monotonic() < deadline:
        time.sleep(0.005)
    procs[1].send_signal(signal.SIGKILL)
    at_kill = len((out / "manifest.jsonl").read_text().splitlines()) - lines_before
    stdout, stderr = run.communicate(timeout=120)
    assert run.returncode == 0, stderr
    assert at_kill < len(names)  # the kill came mid-batch
    summary = json.loads(stdout)
    assert summary["done"] == len(names) and summary["failed"] == 0
    same_as_serial(out, library)
    assert no_temporaries(out)


@pytest.mark.slow
def test_ctrl_c_leaves_whole_outputs_and_a_truthful_manifest(library, tmp_path) -> None:
    out = tmp_path / "out"
    run = subprocess.Popen([sys.executable, "-m", "slicemap_cli.cli.main", "batch", str(library["root"]), "-o",
                            str(out), *RES, "--workers", "2"], env=ENV, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (out / "manifest.jsonl").is_file() or not (
            out / "manifest.jsonl").read_text().strip():
        time.sleep(0.005)
    assert listening_addresses([run.pid]) == {"127.0.0.1"}  # scheduler, nannies, workers, dashboards
    run.send_signal(signal.SIGINT)
    _, stderr = run.communicate(timeout=60)
    assert run.returncode == 130, stderr
    table = rows(out)
    assert table and all(r["status"] == "ok" for r in table.values())
    assert len(table) < len(library["assets"])  # it was stopped mid-batch
    made = {p.relative_to(out).as_posix() for p in out.rglob("*.binvox")}
    assert set(table) <= made  # every row it claims is there, whole
    for name in made:  # and whatever else was finished is whole too
        ref = library["ref"] / Path(name).name
        assert (out / name).read_bytes() == ref.read_bytes()
    time.sleep(0.5)
    assert no_temporaries(out)



def test_sources_folders_globs_and_manifests(tmp_path) -> None:
    for name in ("x/a.stl", "x/y/b.off", "x/y/c.txt", "z.obj"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("")
    found = sources.collect([str(tmp_path / "x")])
    assert [a.relative.as_posix() for a in found] == ["a.stl", "y/b.off"]
    found = sources.collect([str(tmp_path / "x" / "**" / "*.off"), str(tmp_path / "x")])
    assert [a.relative.as_posix() for a in found] == ["y/b.off", "a.stl"]  # each scene once
    (tmp_path / "m.jsonl").write_text('{"path": "x/a.stl", "resolution": 64, "mode": "solid"}\n\n'
                                      '{"path": "z.obj"}\n')
    found = sources.collect([str(tmp_path / "m.jsonl")])
    assert [(a.relative.as_posix(), a.options) for a in found] == [
        ("x/a.stl", {"resolution": 64, "mode": "solid"}), ("z.obj", {})]
    (tmp_path / "m.csv").write_text("path,resolution,robust\nx/y/b.off,48,true\nz.obj,,\n")
    found = sources.collect([str(tmp_path / "m.csv")])
    assert [a.options for a in found] == [{"resolution": 48, "robust": True}, {}]
    for text, phrase in [("path,colour\nz.obj,red\n", "unknown column 'colour'"), ("name\nz.obj\n", "'path' column"),
                         ("path,resolution\nz.obj,lots\n", "resolution 'lots'")]:
        (tmp_path / "bad.csv").write_text(text)
        with pytest.raises(OptionError, match=phrase):
            sources.collect([str(tmp_path / "bad.csv")])
    with pytest.raises(OptionError, match="no such file"):
        sources.collect([str(tmp_path / "missing")])
    with pytest.raises(OptionError, match="matches no scene"):
        sources.collect([str(tmp_path / "*.gltf")])


def test_usage_errors(tmp_path, invoke) -> None:
    (tmp_path / "a.stl").write_text("")
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "a.off").write_text("")
    (tmp_path / "c.csv").write_text("path,mode\na.stl,wobbly\n")
    for args, phrase in [([tmp_path / "a.stl", tmp_path / "b"], "would both write"),
                         ([tmp_path / "c.csv"], "mode 'wobbly' is not one of"),
                         ([tmp_path / "a.stl", "-f", "gif"], "unknown output format"),
                         ([tmp_path / "a.stl", "--robust"], "--robust applies to --mode solid")]:
        result = invoke("batch", *args, "-o", tmp_path / "out")
        assert result.exit_code in (1, 2) and phrase in result.output, result.output
    assert not (tmp_path / "out").exists()


def test_refuse_overwrite_names_the_first_clash_of_the_pairwise_rule(tmp_path) -> None:
    """The overwrite rule resolves each path once (a batch names thousands); the clash it names
    is the first one of the plain pairwise check, on links, hard links and dot paths."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from slicemap_cli.io.paths import OverwriteError, refuse_overwrite

    (tmp_path / "d").mkdir()
    for name in ("a", "b"):
        (tmp_path / name).write_text(name)
    os.link(tmp_path / "a", tmp_path / "hard")
    os.symlink(tmp_path / "b", tmp_path / "soft")
    names = ["a", "b", "hard", "soft", "d/../a", "new", "d/../new", "other"]

    def pairwise(ins: list[str], outs: list[str]) -> str | None:
        def same(x: str, y: str) -> bool:
            if os.path.realpath(x) == os.path.realpath(y):
                return True
            try:
                return os.path.samefile(x, y)
            except OSError:
                return False
        for i, out in enumerate(outs):
            for j, source in enumerate(ins):
                if same(out, source):
                    return f"OUT{i} '{out}' is the input IN{j} '{source}'"
        for i, x in enumerate(outs):
            for j in range(i + 1, len(outs)):
                if same(x, outs[j]):
                    return f"OUT{i} '{x}' and OUT{j} '{outs[j]}'"
        return None

    @settings(max_examples=80, deadline=None)
    @given(st.lists(st.sampled_from(names), max_size=3), st.lists(st.sampled_from(names), max_size=4))
    def check(ins: list[str], outs: list[str]) -> None:
        ins = [str(tmp_path / n) for n in ins]
        outs = [str(tmp_path / n) for n in outs]
        want = pairwise(ins, outs)
        try:
            refuse_overwrite([(f"IN{j}", p) for j, p in enumerate(ins)], [(f"OUT{i}", p) for i, p in enumerate(outs)])
        except OverwriteError as exc:
            assert want is not None and str(exc).startswith(want), (str(exc), want)
        else:
            assert want is None

    check()


@pytest.mark.slow
def test_a_worker_that_dies_is_retried_once_then_the_asset_fails_and_timeouts(tmp_path) -> None:
    """engine.run with a task that kills its own worker process (as a driver crash would): once
    for one job (it succeeds on its second worker), every time for another (failed after two);
    then a job past its timeout."""
    from slicemap_cli.batch import engine

    marker = str(tmp_path / "crashed-once")

    def task(job: dict) -> dict:  # a closure: Dask sends it by value
        import os as _os
        import time as _time

        if job["name"] == "always" or (job["name"] == "once" and not _os.path.exists(marker)):
            if job["name"] == "once":
                open(marker, "w").close()
            _time.sleep(0.05)
            _os.kill(_os.getpid(), 9)
        return {"name": job["name"], "pid": _os.getpid()}

    def slow(job: dict) -> dict:
        import time as _time

        _time.sleep(job["sleep"])
        return {"name": job["name"]}

    jobs = [{"index": i, "name": name} for i, name in enumerate(["fine", "once", "always", "fine2"])]
    outcomes: dict[str, Any] = {}
    record = lambda o: outcomes.__setitem__(o.job["name"], o)  # noqa: E731
    client, cluster = engine.connect(None, 2, False)
    try:
        engine.run(client, jobs, task, timeout=None, on_done=record, on_abandon=lambda job: None)
        # --timeout: the slow job is stopped at its deadline (its worker restarted), the quick one is not
        engine.run(client, [{"index": 9, "name": "slow", "sleep": 30}, {"index": 10, "name": "quick", "sleep": 0}],
                   slow, timeout=1.0, on_done=record, on_abandon=lambda job: None)
    finally:
        client.close()
        cluster.close()
    assert set(outcomes) == {"fine", "once", "always", "fine2", "slow", "quick"}
    assert outcomes["slow"].status == "timeout" and "took longer than --timeout 1 s" in outcomes["slow"].error
    assert outcomes["quick"].status == "ok"
    assert outcomes["fine"].status == outcomes["fine2"].status == "ok"
    assert outcomes["once"].status == "ok" and outcomes["once"].row["name"] == "once"
    assert outcomes["always"].status == "failed" and outcomes["always"].attempts == 2
    assert "died on both tries" in outcomes["always"].error
