"""`quadpend bench`'s harness (not its numbers: speed goals live in the benchmark, never in tests)."""

from __future__ import annotations

import json
import runpy

import pytest
from conftest import REPO_ROOT

BENCH = runpy.run_path(str(REPO_ROOT / "benchmarks" / "bench.py"))


def test_benchmark_names_are_unique_and_selectable():
    names = [name for name, _, _ in BENCH["BENCHMARKS"]]
    assert len(names) == len(set(names))
    assert {"headless", "process_start", "graph", "ring", "recorded", "realtime"} <= set(names)


@pytest.mark.parametrize("argv, message", [
    (["--only", "headles"], "--only must name benchmarks among"),
    (["--only", ","], "--only must name benchmarks among"),
    (["--repeats", "0"], "--repeats must be >= 1, got 0"),
    (["--json", "/nonexistent-dir/b.json"], "the directory of --json /nonexistent-dir/b.json does not exist"),
    # a directory that exists but takes no file: refused before the benchmarks run, not after
    (["--only", "headless", "--json", "/proc/b.json"], "cannot write --json /proc/b.json: No such file or directory"),
    (["--set", "mpc_node.osqp.formulation=dense"], "osqp.formulation must be one of 'auto', 'condensed', 'sparse'"),
    (["--set", "duration_s"], "duration_s"),
])
def test_bad_arguments_get_one_line_naming_the_value(argv, message, capsys):
    assert BENCH["bench_command"](argv) == 1
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_set_changes_every_benchmark_s_configuration_and_is_recorded(tmp_path):
    """``--set`` reaches the configuration each benchmark builds (under its own arms) and the quadpend commands it
    starts, and the JSON file records it."""
    from quadpend_sim.settings import config

    overrides = ("duration_s=2", "mpc_node.osqp.try_unconstrained_first=false")
    context = BENCH["BenchContext"](1, tmp_path, overrides)
    layers = context.layers("sim_node.plant.integrator=euler")
    sim, mpc = (config.node_parameters(layers, node) for node in ("sim_node", "mpc_node"))
    assert (sim["duration_s"], sim["plant.integrator"], mpc["osqp.try_unconstrained_first"]) == (2.0, "euler", False)
    assert context.set_arguments() == ["--set", overrides[0], "--set", overrides[1]]
    out = tmp_path / "bench.json"
    assert BENCH["bench_command"](["--only", "mpc_solves", "--repeats", "1", "--set", "duration_s=2",
                                   "--json", str(out)]) == 0
    results = json.loads(out.read_text())
    assert results["configuration"] == {"set": ["duration_s=2"]}
    assert results["mpc_solve_warm_s"]["n"] == 20  # the solves of a 2 s run, ticks 0, 10, .., 190


def test_headless_benchmark_writes_the_keys_the_reference_file_compares(tmp_path, capsys):
    """The keys of docs/bench-2026-12-14.json that the headless benchmark wrote are still written (so
    --compare divides them), next to the new per-tick quantities; --compare prints their ratios."""
    out = tmp_path / "bench.json"
    reference = REPO_ROOT / "docs" / "bench-2026-12-14.json"
    assert BENCH["bench_command"](["--only", "headless", "--repeats", "1", "--json", str(out),
                                   "--compare", str(reference)]) == 0
    results = json.loads(out.read_text())
    old = json.loads(reference.read_text())
    for key in ("headless_mpc_rk4_s", "headless_mpc_euler_s", "headless_pd_rk4_s"):
        assert key in old and set(results[key]) == set(old[key])
    for key in ("headless_mpc_rk4_cpu_s", "headless_mpc_osqp_every_solve_rk4_s", "headless_mpc_sparse_qp_rk4_s",
                "sim_tick_s", "mpc_hold_tick_s"):
        assert results[key]["n"] >= 1 and results[key]["median"] > 0
    printed = capsys.readouterr().out.splitlines()
    assert any(line.startswith("headless_mpc_rk4_s") and "new/old median" in line for line in printed)


def test_the_viewer_benchmark_s_layout_client_subscribes_to_what_the_shipped_layout_shows():
    """The "layout" client of the viewer benchmark stands for Foxglove with config/foxglove/quadpend.json open: the
    live channels its panels show, not the JSON plot channels only a client subscribing to everything takes."""
    topics = BENCH["_layout_topics"]()
    assert {"/quadpend/scene", "/state", "/attitude_setpoint", "/mpc/diagnostics"} <= set(topics)
    assert not {"/quadpend/plot", "/quadpend/mpc"} & set(topics)


def test_the_viewer_frames_benchmark_s_client_receives_every_frame_it_times(tmp_path):
    """bench_viewer_frames times frames a real client took: the client in its own process receives every frame
    logged (the benchmark raises otherwise, or when it finds no server thread), and each pattern reports the
    bridge process's Python thread and the server's threads."""
    results = BENCH["bench_viewer_frames"](BENCH["BenchContext"](1, tmp_path), frames=40, period_s=0.002)
    received = results["viewer_frames_received"]
    assert received["logged"] == 40 // 8 + 3 * 40  # a frame per batch: an eighth as many
    assert received["value"] == received["logged"]
    for name, _ in BENCH["_FRAME_PATTERNS"]:
        for part in ("python", "server"):
            assert results[f"viewer_frames_{name}_{part}_cpu_s"]["n"] == 1
    assert results["viewer_frames_scene_build_cpu_s"]["median"] > 0


def test_the_latency_floor_benchmark_times_every_answered_tick(tmp_path, ros_domain):
    """bench_realtime_floor times the answers to the ticks it publishes, alone and with the graph's other readers
    (and the listener) in their own processes."""
    results = BENCH["bench_realtime_floor"](BENCH["BenchContext"](1, tmp_path), ticks=60)
    for name in ("realtime_floor_alone", "realtime_floor_with_readers", "realtime_floor_with_readers_and_listener"):
        latency = results[f"{name}_state_to_inputs_latency_s"]
        assert 30 <= latency["n"] <= 60  # as sim_node counts, an answer that comes after the next tick is not
        assert 0 < latency["min"] <= latency["median"] <= latency["max"] < 1.0


def test_the_swing_free_study_reproduces_the_tables_docs_quote(tmp_path):
    """benchmarks/swingfree_pareto.py (headless runs only, deterministic) writes the tables of
    docs/swingfree_pareto.md that docs/controllers.md and the README quote, digit for digit."""
    study = runpy.run_path(str(REPO_ROOT / "benchmarks" / "swingfree_pareto.py"))
    assert study["main"](["--out", str(tmp_path)]) == 0

    def tables(text: str) -> list[str]:
        return [line for line in text.splitlines() if line.startswith("|")]

    written = tables((tmp_path / "swingfree_pareto.md").read_text())
    assert written and written == tables((REPO_ROOT / "docs" / "swingfree_pareto.md").read_text())


def test_the_qp_layout_study_reproduces_the_paper_row_docs_quote():
    """benchmarks/qp_layouts.py's accuracy figures are deterministic: the paper run's state differences from the
    exact optimum (and max |θ2|) that docs/control.md quotes are what the script's own runs give now."""
    study = runpy.run_path(str(REPO_ROOT / "benchmarks" / "qp_layouts.py"))
    name, outer, overlays, overrides = next(iter(study["cases"]()))
    exact = study["fly"](outer, overlays, overrides + study["solver_overrides"]("mpc_node", *study["EXACT"]))[0]
    cells = []
    for arm in study["ARMS"]:
        states = study["fly"](outer, overlays, overrides + study["solver_overrides"]("mpc_node", *arm))[0]
        cells.append(f"{abs(states - exact).max():.1e} / {abs(states[:, 7]).max():.4f}")
    row = next(line for line in (REPO_ROOT / "docs" / "qp_layouts.md").read_text().splitlines()
               if line.startswith(f"| {name} |"))
    documented = [" / ".join(cell.strip().split(" / ")[:2]) for cell in row.strip("|").split("|")[2:]]
    assert cells == documented
