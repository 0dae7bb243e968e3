"""Bad input through the real command line: one line naming the field and the problem,
exit code 2, no traceback, and no output directory left behind."""

import subprocess
import sys
from pathlib import Path

import pytest

GOOD = "[run]\nduration_s = 30.0\n"
CASES = [
    ("syntax error", "[run\nduration_s = 3\n", [], "invalid TOML"),
    ("unknown section", "[runn]\nseed = 1\n", [], "runn: unknown section"),
    ("unknown key", "[demand]\nrate = 100\n", [], "demand.rate: unknown key"),
    ("wrong type", '[run]\nseed = "one"\n', [], "run.seed: must be an integer"),
    ("wrong list type", '[demand]\nrates_veh_h = "fast"\n', [], "demand.rates_veh_h: must be a list"),
    ("negative rate", "[demand]\nrates_veh_h = [-1, 1, 1, 1]\n", [], "rate must be in [0, 3600]"),
    ("zero rates", "[demand]\nrates_veh_h = [0, 0, 0, 0]\n", [], "at least one rate must be > 0"),
    ("shares", "[demand]\nleft = 0.5\n", [], "turning shares must sum to 1"),
    ("zone too short", "[network]\nlengths_m = [30, 250, 250, 250]\n", [], "shorter than the braking distance"),
    ("zone too long", "[network]\nlengths_m = [9000, 250, 250, 250]\n", [], "must be in [20, 5000] m"),
    ("three lengths", "[network]\nlengths_m = [250, 250, 250]\n", [], "needs 4 values"),
    ("conflict model", '[network]\nconflict_model = "magic"\n', [], "network.conflict_model"),
    ("unknown strategy", '[strategy]\nname = "nope"\n', [], "unknown strategy 'nope'"),
    ("unknown controller", '[controller]\nname = "nope"\n', [], "unknown controller 'nope'"),
    ("unknown parameter", '[strategy]\nname = "dr"\nbeta = 1\n', [], "has no parameter 'beta'"),
    ("parameter type", '[strategy]\nname = "dr"\nalpha = "x"\n', [], "must be float"),
    ("impossible parameter", '[strategy]\nname = "dr"\nalpha = -1.0\n', [], "alpha must be >= 0"),
    ("unknown kernel", '[strategy]\nname = "mcts"\nkernel = "gpu"\n', [], "kernel must be one of compiled, python"),
    ("controller parameter", '[controller]\nname = "cbf-qp"\nphi = -1.0\n', [], "phi must be a positive number"),
    ("positive a_min", "[vehicle]\na_min = 3.0\n", [], "vehicle.a_min"),
    ("crossing speed", "[vehicle]\ncrossing_speed = 40.0\n", [], "vehicle.crossing_speed"),
    ("headway", "[headway]\nleft_s = 0\n", [], "headway.left_s"),
    ("duration", "[run]\nduration_s = -5.0\n", [], "run.duration_s"),
    ("missing net", '[network]\nnet = "nowhere.net.xml"\njunction = "J"\n', [], "does not exist"),
    ("junction without net", '[network]\njunction = "J"\n', [], "junction and lonlat need a net"),
    ("cli rate and rates", GOOD, ["--rate", "100", "--rates", "1,2,3,4"], "either --rate or --rates"),
    ("cli lengths", GOOD, ["--lengths", "20,250,250,250"], "shorter than the braking distance"),
    ("cli param", GOOD, ["--strategy", "mcts", "--param", "budget=3"], "has no parameter 'budget'"),
    ("missing scenario", None, [], "cannot read scenario"),
]


def _run_case(workdir: Path, text, extra) -> tuple[subprocess.CompletedProcess, Path]:
    workdir.mkdir()
    scenario = workdir / "s.toml"
    if text is not None:
        scenario.write_text(text)
    out = workdir / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "cavsumo", "run", "--scenario", str(scenario), "--out", str(out), *extra],
        capture_output=True,
        text=True,
        cwd=workdir,
    )
    return proc, out


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory):
    """Every case's command, each in its own directory, two processes at a time (they are
    independent; the suite's time is mostly process start-up here)."""
    from concurrent.futures import ThreadPoolExecutor

    root = tmp_path_factory.mktemp("bad-input")
    with ThreadPoolExecutor(max_workers=2) as pool:
        futures = {
            name: pool.submit(_run_case, root / f"case{i}", text, extra)
            for i, (name, text, extra, _) in enumerate(CASES)
        }
        return {name: f.result() for name, f in futures.items()}


@pytest.mark.parametrize("name, text, extra, fragment", CASES, ids=[c[0] for c in CASES])
def test_bad_input(outcomes, name, text, extra, fragment):
    proc, out = outcomes[name]
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cavsumo: error:"), proc.stderr
    assert fragment in lines[0]
    assert "Traceback" not in proc.stderr
    assert not out.exists() and not any(p.name.startswith(".out") for p in out.parent.iterdir())


def test_at_least_twenty_bad_inputs():
    assert len(CASES) >= 20
