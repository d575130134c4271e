"""Fakes the tests fly against instead of a real autopilot: scripted, deterministic, written
from ``docs/protocol.md`` (not from the bundled bridge, so a client bug cannot hide behind a
matching bridge bug). ``tests/`` is on ``sys.path`` (its conftest), so tests import
``fakes.fake_autopilot`` and ``fakes.hostile_autopilot``.
"""
