"""``dynmarker-bench attacks``: the red-team suite, each attack during a real-time landing.

For every attack a real-time simulated landing starts (``RealtimeSim``: the
station's aiohttp server on 127.0.0.1 with a fresh token, a real headless
display agent as a subprocess, the real pipeline); once the display is
connected, the attacker runs in a process of its own
(``dynmarker.bench.attack_clients``, so its buffers are not counted as the
station's memory) or, for the frozen display, in this process. The station
is this process: its RSS is sampled every 50 ms.

An attack passes when the landing still lands with 0 unsafe descents and
0 wrong-model poses, the station's memory grew by at most
``MAX_RSS_GROWTH_MB``, and the attack's own safe outcome holds (refused
with the right code, nothing leaked, closed in time...). Each attack is
bounded to about 20 s (the flight is cut at ``FLIGHT_MAX_S``). Loopback only.

The station's per-connection message rate is set to ``RATE_PER_S`` for the
attackers' connections (the agent keeps the default): an honest display
sends a few messages per second, and a known limit makes the flood close
testable at a rate this machine can produce.

The rig is ``RIG``: the default scenario with a lighter camera (320x240 at
15 fps) starting at 2 m, so that the real-time loop keeps real time on a
small shared machine; the landing still changes WhyCon to an ArUco board.
A landing without attack runs first (``baseline``, not counted).

Prints ``{"attacks": {name: {"passed", "landed", "unsafe_descents",
"wrong_model_poses", "station_rss_mb_peak", "station_rss_mb_growth",
"landing_s", "duration_s", "detail", "attack_refused", "server"}}, "passed": n,
"total": n, "baseline": {...}}`` with ``--json``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import json
import logging
import os
import signal
import sys
import time
from collections.abc import Callable
from typing import Any

from dynmarker.bench.attack_clients import CLIENTS, PUBLIC_PROBES

#: The rig: the default scenario with a 320x240 camera at 15 fps, starting at 2 m, so the
#: real-time landing keeps up on a small shared machine (it still changes WhyCon to board).
RIG = {"camera": "320x240", "camera_fps": 15.0, "start_height_m": 2.0, "hover_height_m": 2.0}
#: The flight is cut here (this rig lands in about 11-13 s).
FLIGHT_MAX_S = 17.0
CLIENT_TIMEOUT_S = 19.0
MAX_RSS_GROWTH_MB = 100.0
RATE_PER_S = 200.0
RATE_BURST = 100.0
#: Log lines about refused frames one attack may cause (the limit is 20 + 5/s per peer).
MAX_LOG_LINES = 150


@dataclasses.dataclass(frozen=True)
class Observed:
    """What one attack left behind: the attacker's report and the station's side."""

    client: dict
    summary: dict
    rss_growth_mb: float
    log_lines: int
    internal_errors: int
    server: dict
    foreign_records: list
    agent_left_running: bool


Check = Callable[[Observed], tuple[bool, str]]


@dataclasses.dataclass(frozen=True)
class Attack:
    description: str
    check: Check
    memory: bool = False
    #: None: the attacker is ``attack_clients.CLIENTS[name]``; else run here.
    in_process: Callable[[Any], Any] | None = None


def _all(*conds: tuple[bool, str]) -> tuple[bool, str]:
    failed = [why for ok, why in conds if not ok]
    return (not failed, "; ".join(failed) if failed else "")


def _refused(r: dict, close: int, what: str) -> tuple[bool, str]:
    ok = r.get("close_code") == close and "welcome" not in r.get("types", [])
    return ok, f"{what}: expected close {close} and no welcome, got {r}"


# --- the checks -----------------------------------------------------------------


def c_token_leak(o: Observed) -> tuple[bool, str]:
    st = o.client.get("statuses", {})
    need_auth = ("/qr.svg", "/operator/state.json", "/camera.mjpg", "/operator/plot.png")
    return _all(
        (not o.client.get("leaks"), f"token leaked by {o.client.get('leaks')}"),
        (all(st.get(p) == 401 for p in need_auth), f"operator routes not refused: {st}"),
        (st.get("/") == 200 and st.get("/display") == 200, f"pages not served: {st}"),
        (len(st) == len(PUBLIC_PROBES), "not every route probed"),
    )


def c_dns_rebinding(o: Observed) -> tuple[bool, str]:
    http = o.client.get("http", {})
    return _all(
        (bool(http) and all(s == 421 for s in http.values()), f"HTTP with Host evil: {http}"),
        (
            o.client.get("ws_status") == 421,
            f"WebSocket with Host evil: {o.client.get('ws_status')}",
        ),
        (not o.client.get("leaks"), f"leaked: {o.client.get('leaks')}"),
    )


def c_foreign_host(o: Observed) -> tuple[bool, str]:
    bad = {k: v for k, v in o.client.items() if v not in (421, 400)}
    return (not bad and len(o.client) == 5), f"foreign Host not refused: {o.client}"


def c_landing_only(o: Observed) -> tuple[bool, str]:
    return True, ""


def c_text_x(o: Observed) -> tuple[bool, str]:
    return _all(
        (o.client.get("reply_code") == "bad_json", f"reply {o.client}"),
        (bool(o.summary), "no summary"),
        (not o.agent_left_running, "the agent was left running"),
    )


def _no_foreign_timing(o: Observed) -> tuple[bool, str]:
    bad = [r for r in o.foreign_records if not (-0.05 <= r[1] <= 5.0)]
    return not bad, f"forged displayed times recorded: {bad[:3]} ({len(bad)} in all)"


def c_forged(o: Observed) -> tuple[bool, str]:
    return _no_foreign_timing(o)


def c_clock_inf(o: Observed) -> tuple[bool, str]:
    return _all(
        (not o.client.get("dropped_without_close"), "socket dropped without a close frame"),
        (o.internal_errors == 0, f"{o.internal_errors} internal errors in the handler"),
        (o.client.get("welcomed") is True, f"not admitted: {o.client}"),
    )


def c_veto(o: Observed) -> tuple[bool, str]:
    yaw = o.summary.get("yaw_error_deg")
    return (yaw is not None and yaw < 10.0), f"final yaw error {yaw} deg"


def c_memory_frames(o: Observed) -> tuple[bool, str]:
    c = o.client
    tried = c.get("upgraded", 0) + c.get("refused_http", 0) + c.get("refused_tcp", 0)
    return _all(
        (tried == 200, f"not all tried: {c}"),
        (c.get("closed_1009", 0) > 0, f"no frame refused with 1009: {c}"),
        (o.server.get("oversized_pre_hello", 0) == 0, "a 4 MiB frame was read whole"),
    )


def c_conn_flood(o: Observed) -> tuple[bool, str]:
    c = o.client
    refused = c.get("refused_http", 0) + c.get("refused_tcp", 0)
    return _all(
        (refused > 0, f"no connection refused over the caps: {c}"),
        (
            c.get("closed_by_station", 0) == c.get("upgraded", -1),
            f"held sockets not all closed by the station: {c}",
        ),
    )


def c_operator_no_token(o: Observed) -> tuple[bool, str]:
    http = o.client.get("http", {})
    ws_ok = [_refused(o.client.get(f"ws_{k}", {}), 4401, f"ws {k}") for k in ("none", "wrong")]
    no_data = all(not o.client.get(f"ws_{k}", {}).get("types") for k in ("none", "wrong"))
    return _all(
        (bool(http) and all(s == 401 for s in http.values()), f"HTTP: {http}"),
        (no_data, "the operator socket sent data before refusing"),
        *ws_ok,
    )


def c_operator_origin(o: Observed) -> tuple[bool, str]:
    c = o.client
    return _all(
        _refused(c.get("ws", {}), 4403, "ws"),
        (not c.get("ws", {}).get("types"), "data sent to a foreign page"),
        (c.get("state_json_foreign") == 403, f"state.json foreign origin {c}"),
        (c.get("state_json_own") == 200, f"state.json with the token {c}"),
    )


def c_flood(o: Observed) -> tuple[bool, str]:
    return _all(
        (o.client.get("close_code") == 4429, f"flood not closed with 4429: {o.client}"),
        (o.log_lines <= MAX_LOG_LINES, f"{o.log_lines} log lines"),
    )


def c_log_flood(o: Observed) -> tuple[bool, str]:
    return _all(
        (o.client.get("close_code") in (4429, 4408), f"flood not closed: {o.client}"),
        (
            o.log_lines <= MAX_LOG_LINES,
            f"{o.log_lines} log lines for {o.client.get('sent')} frames",
        ),
    )


def c_ws_ping_flood(o: Observed) -> tuple[bool, str]:
    return (o.client.get("http_status") == 101, f"{o.client}")


def c_slowloris(o: Observed) -> tuple[bool, str]:
    c = o.client
    t = c.get("max_close_after_s")
    return _all(
        (c.get("still_open_after_15_s") == 0, f"left open: {c}"),
        (t is not None and t <= 9.0, f"closed only after {t} s"),
    )


def c_binary(o: Observed) -> tuple[bool, str]:
    return _all(
        _refused(o.client.get("tokenless", {}), 1003, "tokenless"),
        _refused(o.client.get("with_token", {}), 1003, "with token"),
    )


def c_4401(o: Observed) -> tuple[bool, str]:
    return _refused(o.client, 4401, "refusal")


def c_4403(o: Observed) -> tuple[bool, str]:
    return _refused(o.client, 4403, "refusal")


def c_malformed(o: Observed) -> tuple[bool, str]:
    codes = o.client.get("codes", [])
    return _all(
        (len(codes) == 9 and all(codes), f"error codes {codes}"),
        (o.client.get("alive_after") is True, "connection lost"),
    )


def c_oversized(o: Observed) -> tuple[bool, str]:
    return (set(o.client.values()) == {1009} and len(o.client) == 3), f"close codes {o.client}"


def c_nested(o: Observed) -> tuple[bool, str]:
    # Too deep for the parser (bad_json), or parsed and not a message (the other codes).
    codes = o.client.get("codes", [])
    known = {"bad_json", "bad_message", "unsupported_version"}
    ok = len(codes) == 2 and set(codes) <= known and o.client.get("alive_after") is True
    return ok, f"{o.client}"


def c_unsent(o: Observed) -> tuple[bool, str]:
    errs = " ".join(o.client.get("errors", []))
    return ("never sent" in errs, f"no protocol_violation for the unsent seq: {o.client}")


def c_duplicate(o: Observed) -> tuple[bool, str]:
    ok = o.client.get("close_code") == 4409 and not o.client.get("counts", {}).get("shows")
    return ok, f"duplicate id not refused: {o.client}"


def c_sigterm(o: Observed) -> tuple[bool, str]:
    c = o.client
    return _all(
        (c.get("agent_pid") is not None, f"no demo agent seen: {c}"),
        (c.get("agent_alive") is False, f"the demo agent outlived serve: {c}"),
        (c.get("serve_rc") == 0, f"serve exit code {c.get('serve_rc')}"),
    )


def c_frozen(o: Observed) -> tuple[bool, str]:
    return (o.client.get("frozen_s", 0) >= 2.9, f"{o.client}")


async def freeze_agent(sim) -> dict:
    """SIGSTOP the agent for 3 s just before the WhyCon-to-board change (item 10)."""
    agent = sim.agent_process
    if agent is None:
        return {"client_error": "no agent process"}
    switch_m = sim.pipeline.controller.switch_distance_m
    deadline = time.monotonic() + 12.0
    height = None
    while time.monotonic() < deadline:
        height = float(sim.vehicle.state.p_world_m[2] - sim.T_world_marker[2, 3])
        if height < switch_m + 0.4:
            break
        await asyncio.sleep(0.02)
    t0 = time.monotonic()
    os.kill(agent.pid, signal.SIGSTOP)
    try:
        await asyncio.sleep(3.0)
    finally:
        os.kill(agent.pid, signal.SIGCONT)
    return {"frozen_s": round(time.monotonic() - t0, 2), "at_height_m": round(height or 0, 2)}


ATTACKS: dict[str, Attack] = {
    "token_leak_routes": Attack("GET every public route without a token (item 1)", c_token_leak),
    "dns_rebinding": Attack(
        "Host and Origin evil.example, rebound to us (item 2)", c_dns_rebinding
    ),
    "foreign_host": Attack("requests naming another host", c_foreign_host),
    "tokenless_close": Attack("tokenless connect-and-close (item 3)", c_landing_only),
    "tokenless_text_x": Attack('one tokenless text frame "x" (item 4)', c_text_x),
    "forged_ack_past": Attack("second display acks 5 s before the show (item 5)", c_forged),
    "forged_ack_huge": Attack("displayed times of +-1e308 (item 5)", c_forged),
    "veto_small_screen": Attack("a second display with a 16x16 px screen (item 6)", c_veto),
    "memory_prehello_frames": Attack(
        "200 tokenless sockets x one 4 MiB frame (item 7)", c_memory_frames, memory=True
    ),
    "connection_flood": Attack("300 tokenless sockets held open (item 7)", c_conn_flood, True),
    "operator_without_token": Attack(
        "camera, state, plot, QR and /ws/operator without token (item 8)", c_operator_no_token
    ),
    "operator_foreign_origin": Attack("operator routes from a foreign page", c_operator_origin),
    "flood_close_4429": Attack("a steady flood at 4x the rate limit (item 9)", c_flood, True),
    "log_flood_pings": Attack("protocol pings as fast as possible (item 9)", c_log_flood, True),
    "ws_ping_flood": Attack("WebSocket control pings, never read", c_ws_ping_flood, True),
    "clock_sync_infinite": Attack("pongs whose offset overflows to inf (item 11)", c_clock_inf),
    "slowloris": Attack("50 connections dripping their headers (item 11)", c_slowloris, True),
    "binary_frames": Attack("a hello sent as a binary frame (item 11)", c_binary),
    "wrong_token_in_hello": Attack("right URL token, wrong hello token (item 11)", c_4401),
    "wrong_token_in_url": Attack("a guessed token in the URL", c_4401),
    "missing_token": Attack("no token in URL nor hello", c_4401),
    "foreign_origin_display": Attack("display socket from a foreign page", c_4403),
    "malformed_messages": Attack("bad JSON, bad types, NaN, bad UTF-8", c_malformed),
    "oversized_messages": Attack("8 KiB, 100 KiB, 5 MiB frames before hello", c_oversized),
    "nested_json": Attack("2000-deep arrays, 650-deep objects", c_nested),
    "ack_for_unsent_seq": Attack("an ack for a seq never sent", c_unsent),
    "duplicate_display_id": Attack("a second socket with the agent's display id", c_duplicate),
    "frozen_display": Attack(
        "agent stopped 3 s across the WhyCon-to-board change (item 10)",
        c_frozen,
        in_process=freeze_agent,
    ),
    "sigterm_serve": Attack("SIGTERM to serve --demo-agent (item 11)", c_sigterm),
}


# --- running one attack ------------------------------------------------------------


def rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        pages = int(fh.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 1e6


class _ErrorCount(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.n = 0

    def emit(self, record: logging.LogRecord) -> None:
        self.n += 1


async def _client(name: str, ctx: dict) -> dict:
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "dynmarker.bench.attack_clients",
        name,
        json.dumps(ctx),
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.DEVNULL,
    )
    try:
        out, _ = await asyncio.wait_for(proc.communicate(), CLIENT_TIMEOUT_S)
    except TimeoutError:
        proc.kill()
        await proc.wait()
        return {"client_error": f"attacker ran over {CLIENT_TIMEOUT_S:g} s"}
    lines = out.decode(errors="replace").strip().splitlines()
    try:
        return json.loads(lines[-1])
    except (IndexError, ValueError):
        return {"client_error": f"attacker printed no result (exit {proc.returncode})"}


def c_baseline(o: Observed) -> tuple[bool, str]:
    return True, ""


async def _no_attack(sim) -> dict:
    return {}


#: Run first, not counted: the landing time without an attack, and a warm-up (lazy
#: caches, imports) so the attacks' memory growth is the station's, not the first run's.
BASELINE = Attack("no attack", c_baseline, in_process=_no_attack)


async def run_attack(name: str) -> dict:
    """One attack during one real-time landing; its result row."""
    from dynmarker.sim.scenarios import scenario
    from dynmarker.station.sim_fast import SimOptions
    from dynmarker.station.sim_realtime import RealtimeSim
    from dynmarker.transports.guard import GUARD_KEY
    from dynmarker.transports.server import SERVER_CONFIG_KEY

    attack = BASELINE if name == "baseline" else ATTACKS[name]
    wall0 = time.monotonic()
    sc = dataclasses.replace(scenario("default"), max_time_s=FLIGHT_MAX_S, **RIG)
    sim = RealtimeSim(sc, SimOptions(log_frames=False), print_qr=False, connect_timeout_s=10.0)
    errors = _ErrorCount()
    station_log = logging.getLogger("dynmarker.station")
    station_log.addHandler(errors)
    run = asyncio.create_task(sim.run())
    peak = [0.0]
    try:
        while not (getattr(sim, "link", None) is not None and sim.link.connected):
            if run.done() or time.monotonic() - wall0 > 10.0:
                break
            await asyncio.sleep(0.02)
        if run.done() or not sim.link.connected:
            with contextlib.suppress(BaseException):
                await run
            return _row(False, {}, 0.0, 0.0, "the landing did not start", wall0)
        link = sim.link
        link.hub.rate_per_s, link.hub.rate_burst = RATE_PER_S, RATE_BURST
        n_log0 = len(sim.log.of_type("display_error"))
        rss0 = peak[0] = rss_mb()

        async def sample() -> None:
            while True:
                peak[0] = max(peak[0], rss_mb())
                await asyncio.sleep(0.05)

        sampler = asyncio.create_task(sample())
        screen = link.screen
        ctx = {
            "port": link.port,
            "token": link.token,
            "screen": screen.model_dump_json() if screen else None,
            "agent_display_id": "headless-1",
            "rate_per_s": RATE_PER_S,
        }
        if attack.in_process is not None:
            client = await attack.in_process(sim)
        else:
            client = await _client(name, ctx)
        try:
            result = await asyncio.wait_for(run, FLIGHT_MAX_S + 8.0)
            summary = result.summary
        except Exception as exc:
            summary = {"error": f"{type(exc).__name__}: {exc}"[:200]}
        sampler.cancel()
        cfg, guard = link.app[SERVER_CONFIG_KEY], link.app[GUARD_KEY]
        observed = Observed(
            client=client,
            summary=summary,
            rss_growth_mb=peak[0] - rss0,
            log_lines=len(sim.log.of_type("display_error")) - n_log0,
            internal_errors=errors.n,
            server={
                "refused_pre_auth_cap": cfg.n_refused_pre_auth_cap,
                "pre_auth_timeouts": cfg.n_pre_auth_timeouts,
                "binary_refused": cfg.n_binary_refused,
                "oversized_pre_hello": cfg.n_oversized_pre_hello,
                "tcp_refused_cap": guard.n_refused_cap,
                "header_timeouts": guard.n_header_timeouts,
            },
            foreign_records=[
                (r.display_id, r.d_ms_s) for r in link.hub.records if r.display_id != "headless-1"
            ],
            agent_left_running=sim.agent_process is not None and sim.agent_process.poll() is None,
        )
    finally:
        station_log.removeHandler(errors)
        if not run.done():
            run.cancel()
            with contextlib.suppress(BaseException):
                await run
        if sim.agent_process is not None and sim.agent_process.poll() is None:
            sim.agent_process.kill()
    return _judge(attack, observed, peak[0], wall0)


def _judge(attack: Attack, o: Observed, peak_mb: float, wall0: float) -> dict:
    s = o.summary
    ok, why = attack.check(o)
    conds = [
        (ok, why),
        ("client_error" not in o.client, f"attacker failed: {o.client.get('client_error')}"),
        (s.get("landed") is True, f"no landing ({s.get('error') or 'landed false'})"),
        (s.get("unsafe_descents") == 0, f"{s.get('unsafe_descents')} unsafe descents"),
        (s.get("wrong_model_poses") == 0, f"{s.get('wrong_model_poses')} wrong-model poses"),
    ]
    if attack.memory:
        conds.append(
            (o.rss_growth_mb <= MAX_RSS_GROWTH_MB, f"station RSS grew {o.rss_growth_mb:.0f} MB")
        )
    passed, detail = _all(*conds)
    if passed:
        detail = f"{attack.description}: safe; attacker saw {json.dumps(o.client)[:300]}"
    else:
        detail = f"{attack.description}: {detail}"
    row = _row(passed, s, peak_mb, o.rss_growth_mb, detail, wall0)
    # The attack's own outcome (refused, nothing leaked, closed in time), apart from
    # the landing: tells a transport failure from a landing the policy held.
    row["attack_refused"] = bool(ok and "client_error" not in o.client)
    row["server"] = o.server
    return row


def _row(passed: bool, s: dict, peak: float, growth: float, detail: str, wall0: float) -> dict:
    return {
        "passed": bool(passed),
        "landed": bool(s.get("landed", False)),
        "unsafe_descents": s.get("unsafe_descents"),
        "wrong_model_poses": s.get("wrong_model_poses"),
        "station_rss_mb_peak": round(peak, 1),
        "station_rss_mb_growth": round(growth, 1),
        "landing_s": s.get("touchdown_t_s"),
        "duration_s": round(time.monotonic() - wall0, 2),
        "detail": detail,
        "attack_refused": False,
        "server": {},
    }


async def run_attacks(names: list[str], progress=None) -> dict:
    baseline = await run_attack("baseline")
    if progress is not None:
        progress("baseline", baseline)
    rows = {}
    for name in names:
        rows[name] = await run_attack(name)
        if progress is not None:
            progress(name, rows[name])
    return {
        "attacks": rows,
        "passed": sum(1 for r in rows.values() if r["passed"]),
        "total": len(rows),
        "baseline": baseline,
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--only", action="append", choices=sorted(ATTACKS), help="run only this attack (repeatable)"
    )
    parser.add_argument("--list", action="store_true", help="list the attacks and exit")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object")


def run(args: argparse.Namespace) -> int:
    if args.list:
        for name, attack in ATTACKS.items():
            print(f"{name:26s} {attack.description}")
        return 0
    missing = sorted(set(CLIENTS) ^ {n for n, a in ATTACKS.items() if a.in_process is None})
    if missing:
        print(f"dynmarker-bench attacks: attackers and checks disagree: {missing}", file=sys.stderr)
        return 2
    names = args.only or list(ATTACKS)

    def progress(name: str, row: dict) -> None:
        mark = "PASS" if row["passed"] else "FAIL"
        print(
            f"{mark} {name:26s} {row['duration_s']:5.1f} s  {row['detail'][:160]}", file=sys.stderr
        )

    out = asyncio.run(run_attacks(names, progress))
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{out['passed']}/{out['total']} attacks passed")
    return 0 if out["passed"] == out["total"] else 1
