"""The fuzzing benchmark (``python -m gcs.bench.fuzz``) on a small scale: a vehicle fed
mutated and random frames, the bus's decoder and guard fed mutated and random payloads."""

from __future__ import annotations

import pytest

from gcs.bench.fuzz import fuzz_bus, fuzz_vehicle, main

pytestmark = pytest.mark.integration


def test_a_fuzzed_vehicle_does_not_crash_and_is_sane_afterwards():
    counts = fuzz_vehicle(5_000, seed=3)
    print(counts)
    assert counts["frames"] == 5_000 and counts["crashes"] == 0 and counts["sane_after"]
    assert counts["fields"] and counts["bytes"] and counts["garbage"]  # every kind was sent
    assert counts["bad"] > 0 and counts["received"] > counts["bad"]
    assert {"COMMAND_LONG", "SET_POSITION_TARGET_LOCAL_NED", "SETUP_SIGNING"} \
        <= set(counts["handled_messages"])


def test_the_fuzzed_bus_decoder_raises_only_decode_errors_and_its_guard_stays_finite():
    counts = fuzz_bus(30_000, seed=5)
    print(counts)
    assert counts["other_error"] == 0
    assert counts["decode_error"] and counts["decoded"] and counts["accepted"]
    dropped = counts["dropped"]
    assert dropped["foreign"] and dropped["signature"] and dropped["physics"]


def test_the_benchmark_prints_its_counts(capsys):
    assert main(["--frames", "500", "--bus", "500", "--seed", "2"]) == 0
    out = capsys.readouterr().out
    assert "'crashes': 0" in out and "'sane_after': True" in out and "bus: {" in out
