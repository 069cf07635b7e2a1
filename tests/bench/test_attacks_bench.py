"""``dynmarker-bench attacks`` through its entry point: real station, real agent, real landing."""

from __future__ import annotations

import json
import subprocess
import sys

from dynmarker.bench.attack_clients import CLIENTS
from dynmarker.bench.attacks import ATTACKS

ROW_KEYS = {
    "passed",
    "landed",
    "unsafe_descents",
    "wrong_model_poses",
    "station_rss_mb_peak",
    "station_rss_mb_growth",
    "landing_s",
    "duration_s",
    "detail",
    "attack_refused",
    "server",
}


def test_the_suite_has_an_attacker_for_every_check_and_at_least_20_attacks():
    in_process = {n for n, a in ATTACKS.items() if a.in_process is not None}
    assert set(CLIENTS) | in_process == set(ATTACKS) and not set(CLIENTS) & in_process
    assert len(ATTACKS) >= 20


def test_two_attacks_through_the_bench_entry_point():
    cmd = [
        sys.executable,
        "-c",
        "import sys; from dynmarker.bench.cli import main; sys.exit(main())",
        "attacks",
        "--only",
        "token_leak_routes",
        "--only",
        "dns_rebinding",
        "--json",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    out = json.loads(proc.stdout)
    assert set(out) == {"attacks", "passed", "total", "baseline"}
    assert set(out["attacks"]) == {"token_leak_routes", "dns_rebinding"} and out["total"] == 2
    for name, row in out["attacks"].items():
        assert set(row) == ROW_KEYS, name
        assert row["passed"] is True and row["attack_refused"] is True, row["detail"]
        assert row["landed"] is True and row["unsafe_descents"] == 0
        assert row["wrong_model_poses"] == 0
        assert 50.0 < row["station_rss_mb_peak"] < 2000.0
        assert row["duration_s"] <= 25.0 and 0 < row["landing_s"] <= 17.0
    assert out["passed"] == 2 and proc.returncode == 0
    leak = out["attacks"]["token_leak_routes"]["detail"]
    assert '"/qr.svg": 401' in leak and '"leaks": []' in leak
    assert '"ws_status": 421' in out["attacks"]["dns_rebinding"]["detail"]
    assert out["baseline"]["landed"] is True
