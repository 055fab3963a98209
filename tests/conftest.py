"""Shared test helpers: where the repository's maps and the tests' own data live, and the hypothesis profiles.

CI (CI=true) replays a fixed set of hypothesis examples so a landing never depends on a lucky draw; locally
every run explores new ones (and keeps failures in .hypothesis/ for replay).  Files are found relative to
this file, never to the working folder.
"""
import os
from pathlib import Path

from hypothesis import settings

ROOT = Path(__file__).resolve().parents[1]
MAPS = ROOT / "maps"
DATA = Path(__file__).resolve().parent / "data"
ROBOT_MAZE = MAPS / "robot_maze.toml"
CAR_MAZE = MAPS / "car_maze.toml"

settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")


def map_text(name: str) -> str:
    """The text of a test map in tests/data/."""
    return (DATA / name).read_text()


def write_map(folder: Path, text: str, name: str = "m.toml") -> Path:
    """Write a map's text to ``folder/name`` and return its path."""
    p = Path(folder) / name
    p.write_text(text)
    return p
