"""Network-layer errors reach the user as one line (exit code 2), never as a traceback.

A conflict model the scenario names but the junction cannot have (the paper's subzones
on a junction that is not a four-arm cross) used to escape as a ValueError. An unknown
conflict-model name in a scenario file is refused by the config already (see the
"conflict model" case of test_bad_input.py); here the model's own lookup is checked too.
"""

import subprocess
import sys
from pathlib import Path

import pytest

from cavsumo.cli import main
from cavsumo.errors import CavsumoError, ConfigError
from cavsumo.network import osm
from cavsumo.network.reader import load_intersection

pytestmark = pytest.mark.sumo

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def town(tmp_path_factory):
    return osm.import_osm(DATA / "small_town.osm", tmp_path_factory.mktemp("town"))


def _subzones_scenario(path: Path, net: Path, junction: str) -> Path:
    path.write_text(
        f'[network]\nnet = "{net}"\njunction = "{junction}"\nconflict_model = "subzones"\n[run]\nduration_s = 30.0\n'
    )
    return path


@pytest.mark.parametrize("junction", ["9", "5"])  # three and five arms: no quadrants
def test_inapplicable_conflict_model_is_a_one_line_cli_error(town, tmp_path, junction):
    scenario = _subzones_scenario(tmp_path / "s.toml", town, junction)
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "cavsumo", "run", "--scenario", str(scenario), "--out", str(out)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cavsumo: error:"), proc.stderr
    assert f"conflict model 'subzones' does not apply at junction {junction}" in lines[0]
    assert "available here: geometry" in lines[0]
    assert "Traceback" not in proc.stderr
    assert not out.exists() and not any(p.name.startswith(".out") for p in tmp_path.iterdir())


def test_conflict_model_lookup_raises_config_errors(town):
    model = load_intersection(town, "9")
    assert list(model.conflicts) == ["geometry"]
    with pytest.raises(ConfigError) as info:
        model.conflict_model("subzones")
    assert isinstance(info.value, CavsumoError) and "\n" not in str(info.value)
    assert "four-arm junction" in str(info.value) and "available here: geometry" in str(info.value)
    with pytest.raises(ConfigError) as info:
        model.conflict_model("bogus")
    text = str(info.value)
    assert "unknown conflict model 'bogus'" in text and "known: subzones, geometry" in text and "\n" not in text


def test_junction_listing_names_the_inapplicable_model(town, tmp_path, capsys):
    scenario = tmp_path / "s.toml"
    scenario.write_text('[network]\nconflict_model = "subzones"\n')
    assert main(["osm", "junctions", str(town), "--scenario", str(scenario), "--as-is"]) == 0
    out = capsys.readouterr().out
    assert "error: conflict model 'subzones' does not apply at junction 9" in out
    assert "ValueError" not in out
