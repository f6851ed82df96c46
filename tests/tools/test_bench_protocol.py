"""`servotune bench --part protocol`: our SDO server and client measured against the canopen
library's peers in the same run (figures only: the speeds themselves are never asserted)."""

import math
import os
import sys

from tools.bench import protocol

PAIRS = ("sdo_server_expedited_upload", "sdo_server_expedited_download",
         "sdo_server_segmented_upload_kB", "sdo_client_expedited_upload",
         "sdo_client_expedited_download", "sdo_client_segmented_upload_kB",
         "sdo_client_block_upload_kB")


def test_bench_protocol_reports_every_pair_with_both_rates_and_ratios():
    mask = os.sched_getaffinity(0)
    figures = protocol.run(quick=True)
    assert os.sched_getaffinity(0) == mask              # the CPU mask is given back
    assert figures["pinned_cpu"] == f"cpu {min(mask)} of {len(mask)} allowed"
    for pair in PAIRS:
        ours, theirs = figures[f"{pair}_ours_per_s"], figures[f"{pair}_canopen_per_s"]
        assert ours > 0 and theirs > 0
        assert math.isclose(figures[f"{pair}_ratio"], ours / theirs)
        assert figures[f"{pair}_ratio_min"] <= figures[f"{pair}_ratio_max"]
        assert figures[f"{pair}_cpu_ratio"] > 0
    assert "canopen" not in figures


def test_bench_protocol_without_canopen_says_so_and_measures_our_side(monkeypatch):
    monkeypatch.setitem(sys.modules, "canopen", None)   # import canopen -> ImportError
    figures = protocol.run(quick=True)
    assert "not installed" in figures["canopen"]
    assert figures["sdo_client_expedited_upload_ours_per_s"] > 0
    assert not any(key.endswith("_ratio") for key in figures)
