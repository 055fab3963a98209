"""Hypothesis profiles: CI (CI=true) replays a fixed set of examples so a landing never depends on a lucky
draw; locally every run explores new ones (and keeps failures in .hypothesis/ for replay)."""
import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
