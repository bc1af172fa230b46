"""forcelfd export: every record of a session appears exactly once, with its values, in the
Parquet, CSV and LeRobot exports (read back with pyarrow, an independent reader)."""

import json

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
import pyarrow.csv as pcsv  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402

from forcelfd.cli import main  # noqa: E402
from forcelfd.export import ExportConfig, export, lerobot_features, records_from_table  # noqa: E402
from forcelfd.session import CYCLE_DTYPE, SessionReader, SessionWriter, new_record  # noqa: E402

MS = 1_000_000


def _random_session(path, rng, demos=((0, 300), (1, 250)), gap=20, action="dq_cmd"):
    """Records of random values in every field (integers too), ``gap`` records between
    demonstrations (demo = -1) and at the start; events and task metadata like teleop's."""
    total = sum(n for _, n in demos) + gap * (len(demos) + 1)
    recs = new_record(total)
    for name in CYCLE_DTYPE.names:
        a = recs[name]
        if a.dtype.kind == "f":
            a[...] = rng.normal(size=a.shape) * 10.0 ** rng.integers(-4, 3)
        else:
            info = np.iinfo(a.dtype)
            a[...] = rng.integers(max(info.min, -(1 << 40)), min(info.max, 1 << 40), size=a.shape, dtype=a.dtype)
    recs["t_ns"] = 5_000_000_000 + np.arange(total) * MS
    recs["demo"] = -1
    w = SessionWriter(path, {"task": {"name": "toy", "action": action}, "clock": {"period_ns": MS}}, block=True)
    i = 0
    for idx, n in demos:
        for _ in range(gap):
            w.put(recs[i])
            i += 1
        recs["demo"][i:i + n] = idx
        w.event("demo_start", t_ns=int(recs["t_ns"][i]), demo=idx, task="toy", start=idx + 1)
        for _ in range(n):
            w.put(recs[i])
            i += 1
        w.event("demo_end", t_ns=int(recs["t_ns"][i - 1]), demo=idx, success=bool(idx % 2))
    for _ in range(gap):
        w.put(recs[i])
        i += 1
    w.close()
    return recs


@pytest.fixture
def sessions(tmp_path, rng):
    a = tmp_path / "in" / "a.mcap"
    b = tmp_path / "in" / "b.mcap"
    return {a: _random_session(a, rng), b: _random_session(b, rng, demos=((0, 120), (1, 90), (2, 60)))}


@pytest.mark.parametrize("fmt", ["parquet", "csv"])
def test_tables_hold_every_record_once_with_its_values(tmp_path, sessions, fmt):
    out = tmp_path / "out"
    summary = export(list(sessions), out, ExportConfig(fmt))
    assert sorted(summary["files"]) == sorted(f"{p.stem}.{ext}" for p in sessions for ext in (fmt, "json"))
    for path, recs in sessions.items():
        table = (pq.read_table(out / f"{path.stem}.parquet") if fmt == "parquet"
                 else pcsv.read_csv(out / f"{path.stem}.csv"))
        back = records_from_table(table, CYCLE_DTYPE)
        assert len(back) == len(recs)
        for name in CYCLE_DTYPE.names:  # bit for bit: floats round-trip through the CSV text too
            np.testing.assert_array_equal(back[name], recs[name], err_msg=name)
        side = json.loads((out / f"{path.stem}.json").read_text())
        reader = SessionReader(path)
        assert side["records"] == len(recs) and side["metadata"]["task"]["action"] == "dq_cmd"
        assert [d["records"] for d in side["demos"]] == [len(d) for d in reader.demos]
        for d in side["demos"]:  # the rows of a demonstration are where the sidecar says
            rows = back[d["first_row"]:d["last_row"] + 1]
            assert (rows["demo"] == d["demo"]).all() and len(rows) == d["records"]
        assert [e["kind"] for e in side["events"]] == [e.kind for e in reader.events]


def test_lerobot_dataset_holds_every_demonstration_record_once(tmp_path, sessions):
    out = tmp_path / "lr"
    summary = export(list(sessions), out, ExportConfig("lerobot"))
    info = json.loads((out / "meta" / "info.json").read_text())
    n_demo = sum(int((r["demo"] >= 0).sum()) for r in sessions.values())
    assert summary["frames"] == info["total_frames"] == n_demo
    assert info["codebase_version"] == "v3.0" and info["fps"] == 1000 and info["total_episodes"] == 5
    data = pq.read_table(out / "data" / "chunk-000" / "file-000.parquet")
    eps = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    assert data.num_rows == n_demo and [e["episode_index"] for e in eps] == list(range(5))
    assert data.column("index").to_pylist() == list(range(n_demo))
    feats = lerobot_features(CYCLE_DTYPE, "dq_cmd")
    assert set(data.column_names) == set(feats) | {"timestamp", "frame_index", "episode_index", "index", "task_index"}
    # rebuild the cycle records from the dataset's columns: exactly the demonstrations' records
    back = np.zeros(data.num_rows, CYCLE_DTYPE)
    for key, (field, spec) in feats.items():
        col = data.column(key)
        values = col.combine_chunks().flatten().to_numpy() if spec["shape"][0] > 1 or CYCLE_DTYPE[field].shape else col.to_numpy()
        back[field] = values.reshape(back[field].shape)
    expected = np.concatenate([r[r["demo"] >= 0] for r in sessions.values()])
    for name in CYCLE_DTYPE.names:
        np.testing.assert_array_equal(back[name], expected[name], err_msg=name)
    np.testing.assert_array_equal(data.column("action").combine_chunks().flatten().to_numpy(),
                                  expected["dq_cmd"].ravel())
    # each episode's range is its demonstration, frame_index from 0, timestamps measured
    ts = data.column("timestamp").to_numpy()
    for e in eps:
        s, t = e["dataset_from_index"], e["dataset_to_index"]
        assert t - s == e["length"]
        assert data.column("episode_index").to_numpy()[s:t].tolist() == [e["episode_index"]] * e["length"]
        assert data.column("frame_index").to_numpy()[s:t].tolist() == list(range(e["length"]))
        np.testing.assert_allclose(ts[s:t], (back["t_ns"][s:t] - back["t_ns"][s]) / 1e9, atol=1e-6)
        assert e["forcelfd/demo"] == int(back["demo"][s])
    stats = json.loads((out / "meta" / "stats.json").read_text())
    np.testing.assert_allclose(stats["observation.wrench"]["mean"], expected["wrench_ext"].mean(0))
    assert stats["action"]["count"] == [n_demo]
    tasks = pq.read_table(out / "meta" / "tasks.parquet").to_pylist()
    assert tasks == [{"task_index": 0, "task": "toy"}]


def test_lerobot_action_follows_the_task(tmp_path, rng):
    path = tmp_path / "p.mcap"
    recs = _random_session(path, rng, demos=((0, 50),), action="q_cmd")
    export([path], tmp_path / "lr", ExportConfig("lerobot"))
    data = pq.read_table(tmp_path / "lr" / "data" / "chunk-000" / "file-000.parquet")
    np.testing.assert_array_equal(data.column("action").combine_chunks().flatten().to_numpy(),
                                  recs["q_cmd"][recs["demo"] >= 0].ravel())
    assert "forcelfd.dq_cmd" in data.column_names and "forcelfd.q_cmd" not in data.column_names


def test_cli_refuses_to_overwrite_and_names_the_fix(tmp_path, sessions, capsys):
    out = tmp_path / "out"
    files = [str(p) for p in sessions]
    assert main(["export", *files, "--format", "parquet", "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["format"] == "parquet" and len(summary["sessions"]) == 2
    before = {p: p.read_bytes() for p in out.iterdir()}
    assert main(["export", *files, "--format", "parquet", "--out", str(out)]) != 0
    err = capsys.readouterr().err
    assert "--overwrite" in err and len(err.strip().splitlines()) == 1
    assert {p: p.read_bytes() for p in out.iterdir()} == before
    assert main(["export", *files, "--format", "parquet", "--out", str(out), "--overwrite"]) == 0
    assert not list(out.glob("*.part"))
    # a session that is not one: one line, nothing written
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not a session")
    assert main(["export", str(bad), "--format", "csv", "--out", str(tmp_path / "o2")]) != 0
    assert len(capsys.readouterr().err.strip().splitlines()) == 1 and not (tmp_path / "o2").exists()


def test_lerobot_overwrite_leaves_no_stale_data_file(tmp_path, sessions):
    out = tmp_path / "lr"
    export(list(sessions), out, ExportConfig("lerobot"))
    stale = out / "data" / "chunk-000" / "file-001.parquet"
    stale.write_bytes((out / "data" / "chunk-000" / "file-000.parquet").read_bytes())
    export(list(sessions)[:1], out, ExportConfig("lerobot", overwrite=True))
    assert not stale.exists()
    assert json.loads((out / "meta" / "info.json").read_text())["total_episodes"] == 2


def test_lerobot_at_a_lower_rate_keeps_every_nth_record_of_each_demonstration(tmp_path, sessions):
    out = tmp_path / "lr50"
    summary = export(list(sessions), out, ExportConfig("lerobot", rate_hz=50))
    assert summary["fps"] == 50 and summary["every"] == 20
    data = pq.read_table(out / "data" / "chunk-000" / "file-000.parquet")
    eps = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    expected = [d.records[::20] for p in sessions for d in SessionReader(p).demos]
    assert [e["length"] for e in eps] == [len(x) for x in expected]
    np.testing.assert_array_equal(data.column("forcelfd.t_ns").to_numpy(), np.concatenate(expected)["t_ns"])
    assert json.loads((out / "meta" / "info.json").read_text())["fps"] == 50
    with pytest.raises(Exception, match="whole number of Hz"):
        export(list(sessions), tmp_path / "lr300", ExportConfig("lerobot", rate_hz=300))


def test_a_truncated_session_exports_what_it_holds_and_says_so(tmp_path, sessions, capsys):
    src = next(iter(sessions))
    cut = tmp_path / "cut.mcap"
    data = src.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])  # a recording killed before it closed
    with pytest.warns(UserWarning):
        held = SessionReader(cut).records
    assert main(["export", str(cut), "--format", "parquet", "--out", str(tmp_path / "o"), "--json"]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "truncated" in err
    back = records_from_table(pq.read_table(tmp_path / "o" / "cut.parquet"), CYCLE_DTYPE)
    assert 0 < len(back) < len(sessions[src])
    np.testing.assert_array_equal(back, held)


@pytest.mark.parametrize("fmt", ["parquet", "csv"])
def test_a_session_cut_before_its_first_chunk_exports_an_empty_table(tmp_path, sessions, capsys, fmt):
    """Killed before any chunk closed: no record to read, so the table has every column and
    no row (it crashed on reshaping zero records), with the warning."""
    from cuts import cut_before_first_record

    cut = cut_before_first_record(next(iter(sessions)), tmp_path / "cut.mcap")
    src = next(iter(sessions))
    assert main(["export", str(cut), "--format", fmt, "--out", str(tmp_path / "o")]) == 0
    assert "truncated" in capsys.readouterr().err
    path = tmp_path / "o" / f"cut.{fmt}"
    table = pq.read_table(path) if fmt == "parquet" else pcsv.read_csv(path)
    back = records_from_table(table, CYCLE_DTYPE) if fmt == "parquet" else None
    assert table.num_rows == 0 and table.num_columns == pq.read_table(_full(tmp_path, src)).num_columns
    assert back is None or len(back) == 0


def _full(tmp_path, src):
    export([src], tmp_path / "full", ExportConfig("parquet"))
    return tmp_path / "full" / f"{src.stem}.parquet"
