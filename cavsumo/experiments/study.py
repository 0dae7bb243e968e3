"""The study's choices, in `root/study.json`: which of the two delays is compared with the
paper's, the profile's name and why (written by `cavsumo reproduce` and `cavsumo sweep
--profile`, read by the report)."""

from __future__ import annotations

import json
from pathlib import Path

from cavsumo.errors import CavsumoError

# the two delay definitions: summary column and name
DELAYS = {"stop_line": ("mean_delay_s", "stop line"), "exit": ("mean_delay_exit_s", "conflict-zone exit")}


def load_study(root: Path) -> dict:
    """The study's choices from `root/study.json` (optional): which delay is compared with the
    paper's ("stop_line", the paper's written definition, by default, or "exit"), the profile's
    name and why. A bad file is an error rather than a silent default."""
    path = Path(root) / "study.json"
    study = {"delay": "stop_line", "profile": None, "why": None}
    if not path.exists():
        return study
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise CavsumoError(f"{path}: cannot read ({exc})") from None
    if not isinstance(data, dict):
        raise CavsumoError(f"{path}: must be a JSON object")
    study.update({k: data[k] for k in ("delay", "profile", "why") if k in data})
    if study["delay"] not in DELAYS:
        raise CavsumoError(f'{path}: "delay" must be "stop_line" or "exit", got {study["delay"]!r}')
    for key in ("profile", "why"):
        if study[key] is not None and not isinstance(study[key], str):
            raise CavsumoError(f'{path}: "{key}" must be a string')
    return study


def other_delay(delay: str) -> str:
    """The delay definition that is not `delay`."""
    return "exit" if delay == "stop_line" else "stop_line"


def record_study(out: Path, profile) -> None:
    """Write OUT/study.json for `profile` (a cavsumo.experiments.sweep.Profile); refuse to mix two
    profiles' runs in one directory (an unreadable file is overwritten)."""
    out = Path(out)
    try:
        before = load_study(out)["profile"]
    except CavsumoError:
        before = None
    if before not in (None, profile.name):
        raise CavsumoError(f"{out} holds a study under profile {before!r}, not {profile.name!r}: use another --out")
    out.mkdir(parents=True, exist_ok=True)
    study = {"profile": profile.name, "delay": profile.delay, "why": profile.why, "profile_file": profile.path}
    (out / "study.json").write_text(json.dumps(study, indent=2) + "\n", encoding="utf-8")
