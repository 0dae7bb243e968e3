"""`cavsumo bench strategies`, `optimality`, `sweep` and `network` on tiny sizes: the machine line,
both kernels in one run, the CSV rows, the proof shares. Figures are not asserted (they are
benchmarks, docs/measurements.md); their consistency is."""

from __future__ import annotations

import csv
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from cavsumo.cli import main


def read(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_bench_strategies_measures_both_kernels_and_names_the_machine(tmp_path, capsys):
    out = tmp_path / "s.csv"
    assert main(["bench", "strategies", "--sizes", "4,8", "--samples", "2", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert text.startswith("machine: ") and "numba " in text.splitlines()[0] and "cores" in text.splitlines()[0]
    rows = read(out)
    labels = {r["strategy"] for r in rows}
    assert {"fifo", "modified-fifo", "dr", "dr[python]", "mcts", "mcts[python]", "exact", "exact[python]"} <= labels
    assert {r["n_vehicles"] for r in rows} == {"4", "8"}
    for r in rows:
        assert float(r["wall_ms_max"]) >= float(r["wall_ms_mean"]) > 0
        assert float(r["sequences_mean"]) >= 1
    assert "compiled / python sequences in the same budget" in text


def test_bench_optimality_by_size_reports_gaps_and_proof_shares(tmp_path, capsys):
    out = tmp_path / "o.csv"
    argv = ["bench", "optimality", "--sizes", "5,7", "--samples", "3", "--exact-budget-s", "5", "--out", str(out)]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert text.startswith("machine: ")
    rows = read(out)
    proofs = [r for r in rows if r["strategy"] == "exact (proof)"]
    assert [r["n_vehicles"] for r in proofs] == ["5", "7"]
    for r in proofs:
        assert r["samples"] == "3"
        assert float(r["proven_share"]) == 1.0  # 7 CAVs are proven in far less than 5 s
        assert 0.0 <= float(r["proven_100ms_share"]) <= 1.0
    gaps = [r for r in rows if r["strategy"] != "exact (proof)"]
    assert {r["strategy"] for r in gaps} == {"fifo", "modified-fifo", "dr", "mcts"}
    for r in gaps:  # against a proven optimum no strategy can be better
        assert float(r["gap_mean_pct"]) >= -1e-6 and float(r["gap_max_pct"]) >= float(r["gap_mean_pct"]) - 1e-9


def exit_code(argv) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse refuses a malformed option value
        return int(exc.code)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--sizes", "0,5"], "sizes must be >= 1"),
        (["--sizes", "five"], "expected comma-separated integers"),
        (["--exact-budget-s", "0"], "--exact-budget-s must be > 0"),
    ],
)
def test_bench_rejects_impossible_options(argv, message, capsys):
    assert exit_code(["bench", "optimality", *argv]) == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, message", [(["--repeat", "0"], "--repeat must be >= 1"), (["--duration", "0"], "--duration must be > 0")]
)
def test_bench_network_rejects_impossible_options_before_running(argv, message, tmp_path, capsys):
    out = tmp_path / "n.csv"
    assert exit_code(["bench", "network", *argv, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err and not out.exists()


@pytest.mark.sumo
def test_bench_network_reports_medians_and_the_first_run_apart(tmp_path, capsys):
    """`cavsumo bench network` on a short grid6 run, twice in one process: every junction
    controlled, both ratios consistent with their times, the first run's total on its own."""
    out = tmp_path / "n.csv"
    assert main(["bench", "network", "--duration", "60", "--repeat", "2", "--out", str(out)]) == 0
    assert capsys.readouterr().out.startswith("machine: ")
    (row,) = read(out)
    assert row["network"] == "grid6.net.xml" and row["strategy"] == "dr" and int(row["junctions"]) == 10
    assert int(row["vehicles"]) > 0
    bare, loop, total = float(row["bare_sumo_s"]), float(row["cavsumo_loop_s"]), float(row["cavsumo_total_s"])
    first = float(row["cavsumo_first_total_s"])
    assert 0 < bare and 0 < loop < total and first > 0
    assert first != total  # the first run alone, not the median of two (which is their mean)
    assert float(row["ratio_loop"]) == pytest.approx(loop / bare, rel=1e-3)
    assert float(row["ratio_total"]) == pytest.approx(total / bare, rel=1e-3)
    assert float(row["ratio_first_total"]) == pytest.approx(float(row["cavsumo_first_total_s"]) / bare, rel=1e-3)
    # the loop split into SUMO's own steps and the work between them; bare SUMO's steps within its run
    steps, between = float(row["cavsumo_sumo_steps_s"]), float(row["cavsumo_between_steps_s"])
    assert 0 < steps < loop and 0 < between < loop
    assert 0 < float(row["bare_sumo_steps_s"]) < bare
    assert float(row["ratio_sumo_steps"]) == pytest.approx(steps / float(row["bare_sumo_steps_s"]), rel=1e-3)


@pytest.mark.sumo
def test_bench_sweep_times_forked_and_fresh_members(tmp_path, capsys):
    """`cavsumo bench sweep`: 1 and 2 workers with forked members, 1 worker with fresh processes
    (cavsumo.processes); the ratios are the figures' own."""
    out = tmp_path / "sweep.csv"
    assert main(["bench", "sweep", "--count", "2", "--duration", "10", "--out", str(out)]) == 0
    assert capsys.readouterr().out.startswith("machine: ")
    (row,) = read(out)
    fig = {k: float(v) for k, v in row.items()}
    for key in ("workers_1_s", "workers_2_s", "workers_1_fresh_s"):
        assert fig[key] > 0
    assert fig["speedup"] == pytest.approx(fig["workers_1_s"] / fig["workers_2_s"])
    assert fig["fork_speedup"] == pytest.approx(fig["workers_1_fresh_s"] / fig["workers_1_s"])


def _benchmark_script(name: str, *args: str) -> list[str]:
    """Run benchmarks/NAME with `args`; its output lines, the first naming the machine."""
    script = Path(__file__).resolve().parent.parent / "benchmarks" / name
    done = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    lines = done.stdout.splitlines()
    assert lines[0].startswith("machine: ")
    return lines


@pytest.mark.sumo
def test_libsumo_from_cpp_reads_what_the_python_module_reads():
    """benchmarks/libsumo_from_cpp.py: its C++ library, linked against the wheel's libsumo, reads the
    same speeds, odometers, fuel and leader gaps as libsumo's Python module in the same process."""
    if shutil.which("g++") is None:
        pytest.skip("g++ is not installed")
    lines = _benchmark_script("libsumo_from_cpp.py", "--duration", "160", "--every", "10")
    seen = next(line for line in lines if line.startswith("vehicles read:"))
    count, differ = (int(part.split(":")[1]) for part in seen.split(";"))
    assert count > 0 and differ == 0
    costs = [line for line in lines if "µs a vehicle" in line]
    assert len(costs) == 4 and all(float(line.split(":")[1].split()[0]) > 0 for line in costs)


@pytest.mark.sumo
def test_sumo_step_costs_reads_the_same_values_both_ways():
    """benchmarks/sumo_step_costs.py: every mode simulates the same vehicles (no mode changes how
    they drive), and the calls and the subscriptions read the same values."""
    lines = _benchmark_script("sumo_step_costs.py", "--duration", "120", "--repeat", "1")
    rows = {line.split(":")[0].split()[-1]: line.split(":", 1)[1] for line in lines[1:]}
    assert set(rows) == {"bare", "influenced", "calls", "subscriptions", "busy"}
    counts = {int(row.split(",")[2].split()[0]) for row in rows.values()}
    assert len(counts) == 1 and counts.pop() > 0
    sums = {row.split("sum read")[1].strip() for mode, row in rows.items() if mode in ("calls", "subscriptions")}
    assert len(sums) == 1


@pytest.mark.sumo
def test_control_step_cost_times_the_three_ways_at_real_states():
    """benchmarks/control_step_cost.py: it times Planner.control at states of the network
    benchmark's run, each way over the same calls and CAVs."""
    lines = _benchmark_script("control_step_cost.py", "--duration", "400", "--every", "20", "--calls", "5")
    calls = next(line for line in lines if line.startswith("calls timed:"))
    assert int(calls.split(";")[0].split(":")[1]) > 0 and float(calls.split(":")[-1]) >= 1.0
    ways = {line.split(":")[0].strip(): line.split(":", 1)[1] for line in lines if "µs a CAV" in line}
    assert set(ways) == {"getLeader only", "no safe_speed", "as it is"}
    assert all(float(row.split()[0]) > 0 for row in ways.values())


def test_guard_geometry_times_both_ways_over_the_same_blocks():
    """benchmarks/guard_geometry.py: the compiled and the numpy way find the same blocks on a real
    net, and each is timed."""
    lines = _benchmark_script("guard_geometry.py", "--net", "game/grid6/grid6.net.xml", "--repeat", "1")
    counts = next(line for line in lines if line.startswith("junctions:"))
    assert counts.endswith("same: True") and int(counts.split(";")[1].split(":")[1]) > 0
    ways = {line.split(":")[0].strip(): float(line.split(":")[1].split()[0]) for line in lines if line.endswith(" s")}
    assert set(ways) == {"compiled", "numpy"} and all(v > 0 for v in ways.values())
