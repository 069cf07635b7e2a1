"""The conformance kit against a display: plays the station's side, checks PROTOCOL.md.

The kit listens like a station (``/ws/display``, and the display page with
``/aruco/*.json`` so a browser can be pointed at it); the display under test
connects, and the kit walks it through every rule a display must follow,
sending also what a conforming station never would. Each rule is a named
check in the report (``conformance_report.Report``). The last step closes
with 4401, after which a conforming display stops.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import re
from dataclasses import dataclass

from aiohttp import WSMsgType, web

from dynmarker.bench.conformance_peer import Frame, Peer, describe, error_frame, now, of_type
from dynmarker.bench.conformance_report import Report
from dynmarker.markers.screen import ScreenGeometry

MAX_MESSAGE_BYTES = 256 * 1024
#: How long a display may take for an answer that needs no drawing (pong, received, error).
REPLY_S = 1.0
#: How long to wait for a displayed-ack (drawing a large board takes a while on a slow box).
DISPLAYED_S = 5.0
#: How long a silence must last to count as "no answer".
QUIET_S = 0.5


@dataclass
class KitServer:
    """The kit's listening side: hands every display connection over as a Peer."""

    host: str = "127.0.0.1"
    port: int = 0
    web_pages: bool = True

    def __post_init__(self) -> None:
        self.connections: asyncio.Queue[Peer] = asyncio.Queue()
        self.runner: web.AppRunner | None = None

    async def start(self) -> KitServer:
        app = web.Application()
        if self.web_pages:
            # The station's own page and dictionary routes, so a browser can load the display.
            from dynmarker.transports.web_routes import access_policy, add_web_routes

            add_web_routes(app)
            # Displays elsewhere name this machine in their Host header: allow its addresses.
            hosts = [self.host]
            try:
                from dynmarker.transports.tls import station_addresses

                hosts += station_addresses(self.host)
            except ImportError:
                pass
            access_policy(app).allow_hosts(hosts)
        app.router.add_get("/ws/display", self._handler)
        self.runner = web.AppRunner(app, handle_signals=False)
        await self.runner.setup()
        site = web.TCPSite(self.runner, self.host, self.port)
        await site.start()
        self.port = self.runner.addresses[0][1]
        return self

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}/ws/display"

    @property
    def page_url(self) -> str:
        return f"http://{self.host}:{self.port}/display"

    async def stop(self) -> None:
        if self.runner is not None:
            await self.runner.cleanup()
            self.runner = None

    async def _handler(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(max_msg_size=4 * 1024 * 1024, compress=False)
        await ws.prepare(request)

        async def close(code: int, reason: str) -> None:
            await ws.close(code=code, message=reason.encode()[:120])

        peer = Peer(ws.send_str, ws.send_bytes, close)
        self.connections.put_nowait(peer)
        try:
            async for msg in ws:
                if msg.type == WSMsgType.TEXT:
                    peer.deliver_text(msg.data)
                elif msg.type == WSMsgType.BINARY:
                    peer.deliver_binary()
                elif msg.type == WSMsgType.ERROR:
                    break
        finally:
            peer.deliver_close(ws.close_code, "")
        return ws


def _show(seq: int, config_id: int, spec: dict, t_sent: float = 100.0) -> dict:
    return {
        "version": 1,
        "type": "show",
        "seq": seq,
        "config_id": config_id,
        "spec": spec,
        "t_sent_station_s": t_sent,
    }


def _ping(ping_id: int, t1: float) -> dict:
    return {"version": 1, "type": "ping", "ping_id": ping_id, "t1_station_s": t1}


def _welcome(display_id: str) -> dict:
    return {
        "version": 1,
        "type": "welcome",
        "session_id": "kit-1",
        "display_id": display_id,
        "read_only": False,
    }


def specs_for(screen: ScreenGeometry) -> dict[str, dict]:
    """Specs sized to the display's screen: each fits, except ``unfit``."""
    w, h = screen.size_mm
    m = min(w, h)
    return {
        "whycon": {
            "kind": "whycon",
            "outer_diameter_mm": 0.5 * m,
            "inner_diameter_mm": 0.25 * m,
            "center_offset_mm": [0.0, 0.0],
        },
        "board": {
            "kind": "aruco_board",
            "dictionary": "DICT_4X4_50",
            "ids": [3],
            "cols": 1,
            "rows": 1,
            "marker_length_mm": 0.5 * m,
            "separation_mm": 0.0,
            "rotation_deg": 0.0,
            "center_offset_mm": [0.0, 0.0],
        },
        "board2x2": {
            "kind": "aruco_board",
            "dictionary": "DICT_4X4_100",
            "ids": [4, 5, 6, 7],
            "cols": 2,
            "rows": 2,
            "marker_length_mm": 0.2 * m,
            "separation_mm": 0.05 * m,
            "rotation_deg": 90.0,
            "center_offset_mm": [0.05 * m, -0.05 * m],
        },
        "blank": {"kind": "blank", "center_offset_mm": [0.0, 0.0]},
        # Outer diameter alone as wide as the screen: with the quiet zone it cannot fit.
        "unfit": {
            "kind": "whycon",
            "outer_diameter_mm": min(10_000.0, max(w, h)),
            "inner_diameter_mm": min(10_000.0, max(w, h)) / 2,
            "center_offset_mm": [0.0, 0.0],
        },
    }


class DisplayKit:
    """Walks one display through the spec. ``run()`` returns the Report."""

    def __init__(self, server: KitServer, *, connect_timeout_s: float = 30.0) -> None:
        self.server = server
        self.connect_timeout_s = connect_timeout_s
        self.r = Report()
        self.peers: list[Peer] = []
        self.offset_s: float | None = None  # display clock - kit clock, min-rtt sample
        self.rtt_s = math.inf
        self._ping_id = 0
        self._pong_t2: list[float] = []

    # --- helpers ------------------------------------------------------------------

    async def _connection(self, timeout_s: float) -> Peer | None:
        try:
            peer = await asyncio.wait_for(self.server.connections.get(), timeout_s)
        except TimeoutError:
            return None
        self.peers.append(peer)
        return peer

    async def _ping(self, peer: Peer) -> Frame | None:
        """One ping; the pong (or None). Keeps the min-rtt clock offset."""
        pid = self._ping_id
        self._ping_id += 1
        t1 = now()
        await peer.send(_ping(pid, t1))
        f = await peer.expect(of_type("pong", ping_id=pid), REPLY_S)
        if f is not None:
            m = f.msg
            rtt = (f.t_s - t1) - (m.t3_display_s - m.t2_display_s)
            if rtt < self.rtt_s:
                self.rtt_s = rtt
                self.offset_s = ((m.t2_display_s - t1) + (m.t3_display_s - f.t_s)) / 2
            self._pong_t2.append(m.t2_display_s)
        return f

    def _kit_time(self, t_display_s: float) -> float:
        return t_display_s - (self.offset_s or 0.0)

    async def _acks(self, peer: Peer, seq: int, timeout_s: float) -> tuple[Frame | None, ...]:
        """The received and displayed acks of ``seq`` (either may be None)."""
        received = displayed = None
        deadline = now() + timeout_s
        while (received is None or displayed is None) and (left := deadline - now()) > 0:
            f = await peer.expect(
                lambda f: f.msg is not None and f.msg.type in ("ack", "error"), left
            )
            if f is None:
                break
            m = f.msg
            if m.type == "error" or m.seq != seq:
                continue
            if m.stage == "received" and received is None:
                received = f
            elif m.stage == "displayed" and displayed is None:
                displayed = f
        return received, displayed

    async def _refused_with(self, peer: Peer, text: str, code: str, name: str, seq=None) -> None:
        """Send ``text``; check that the answer is an error of ``code`` (and seq)."""
        await peer.send(text)
        f = await peer.expect(
            lambda f: f.msg is not None and f.msg.type in ("error", "ack"), REPLY_S
        )
        ok = f is not None and f.msg.type == "error" and f.msg.code == code
        if ok and seq is not None:
            ok = f.msg.seq == seq
        self.r.check(name, ok, describe([f]) if f else f"no answer within {REPLY_S:g} s")

    # --- the walk ------------------------------------------------------------------

    async def run(self) -> Report:
        peer = await self._connection(self.connect_timeout_s)
        if not self.r.check("connects", peer is not None, f"within {self.connect_timeout_s:g} s"):
            return self.r
        screen = await self._hello(peer)
        if screen is None:
            return self.r
        await self._clock(peer)
        state = await self._shows(peer, screen)
        await self._bad_input(peer, state)
        await self._reconnect(peer, screen)
        await self._all_valid()
        return self.r

    async def _hello(self, peer: Peer) -> ScreenGeometry | None:
        r = self.r
        first = await peer.next(3.0)
        r.check(
            "hello_first",
            first is not None and first.obj is not None and first.obj.get("type") == "hello",
            describe([first]) if first else "nothing",
        )
        if first is None or first.msg is None or first.msg.type != "hello":
            r.check("hello_valid", False, first.error if first else "no hello")
            return None
        r.check("hello_valid", True, first.text[:200])
        hello = first.msg
        self.display_id = hello.display_id
        self.hello_text = first.text
        # Silence: the display must resend the identical hello about once a second.
        repeats = [f for f in await peer.collect(2.6) if f.kind == "text"]
        hellos = [f for f in repeats if f.msg is not None and f.msg.type == "hello"]
        gaps = [b.t_s - a.t_s for a, b in zip([first, *hellos], hellos, strict=False)]
        r.check(
            "hello_resent_while_unanswered",
            len(hellos) >= 2 and all(0.5 <= g <= 1.6 for g in gaps),
            f"{len(hellos)} resent, gaps {gaps}",
        )
        r.check(
            "hello_resent_identical",
            bool(hellos) and all(h.msg == hello for h in hellos),
            describe(hellos[:1]),
        )
        await peer.send(_welcome(hello.display_id))
        later = await peer.collect(1.4)
        more = [f for f in later if f.msg is not None and f.msg.type == "hello"]
        r.check("hello_stops_after_welcome", not more, f"{len(more)} hellos after the welcome")
        await peer.send(_welcome(hello.display_id))  # a repeated welcome: nothing to say
        extra = await peer.collect(QUIET_S)
        r.check(
            "repeated_welcome_ignored", not [f for f in extra if f.kind == "text"], describe(extra)
        )
        return hello.screen

    async def _clock(self, peer: Peer) -> None:
        r = self.r
        t1 = now()
        await peer.send(_ping(self._ping_id, 4321.125))
        f = await peer.expect(of_type("pong"), REPLY_S)
        self._ping_id += 1
        r.check("pong_answers_ping", f is not None, describe([f]) if f else "no pong within 1 s")
        if f is not None:
            m = f.msg
            r.check(
                "pong_echoes_ping_id_and_t1",
                m.ping_id == self._ping_id - 1 and m.t1_station_s == 4321.125,
                f.text[:200],
            )
            r.check("pong_t3_not_before_t2", m.t3_display_s >= m.t2_display_s, f.text[:200])
            r.check("pong_prompt", f.t_s - t1 < 0.25, f"{(f.t_s - t1) * 1000:.1f} ms")
        # A burst like the station's: every ping gets its own pong.
        ids = []
        for _ in range(5):
            pid = self._ping_id
            self._ping_id += 1
            ids.append(pid)
            await peer.send(_ping(pid, now()))
            await asyncio.sleep(0.02)
        got = [x for x in await peer.collect(REPLY_S) if x.msg is not None and x.msg.type == "pong"]
        r.check(
            "pong_every_ping",
            sorted(p.msg.ping_id for p in got) == ids,
            f"pings {ids}, pongs {[p.msg.ping_id for p in got]}",
        )
        t2s = ([] if f is None else [f.msg.t2_display_s]) + [p.msg.t2_display_s for p in got]
        self._pong_t2 = []
        for _ in range(3):
            await self._ping(peer)
        t2s += self._pong_t2  # in the order the pings were sent
        r.check(
            "display_clock_monotonic",
            all(b >= a for a, b in zip(t2s, t2s[1:], strict=False)) and len(t2s) >= 3,
            f"t2 {t2s[:8]}",
        )

    async def _shows(self, peer: Peer, screen: ScreenGeometry) -> dict:
        r = self.r
        specs = specs_for(screen)
        t0 = await peer.send(_show(0, 100, specs["whycon"], 7.5))
        received, displayed = await self._acks(peer, 0, DISPLAYED_S)
        r.check(
            "show_acked_received",
            received is not None and received.t_s - t0 < REPLY_S,
            describe([received]) if received else "none",
        )
        r.check(
            "ack_names_the_show",
            received is not None
            and received.msg.config_id == 100
            and (displayed is None or displayed.msg.config_id == 100),
            "config_id 100",
        )
        r.check(
            "show_acked_displayed",
            displayed is not None,
            describe([displayed]) if displayed else f"none within {DISPLAYED_S:g} s",
        )
        slack = (self.rtt_s if math.isfinite(self.rtt_s) else 0.05) + 0.005
        if received is not None:
            t_rx = self._kit_time(received.msg.t_display_s)
            r.check(
                "received_time_is_arrival",
                t0 - slack <= t_rx <= received.t_s + slack,
                f"{(t_rx - t0) * 1000:+.2f} ms after the send (slack {slack * 1000:.1f})",
            )
        if received is not None and displayed is not None:
            r.check(
                "received_before_displayed",
                received.t_s <= displayed.t_s
                and received.msg.t_display_s <= displayed.msg.t_display_s,
                f"{received.msg.t_display_s} then {displayed.msg.t_display_s}",
            )
            tb = self._kit_time(displayed.msg.t_display_s)
            r.check(
                "displayed_time_plausible",
                t0 - slack <= tb <= displayed.t_s + slack,
                f"tb {(tb - t0) * 1000:+.2f} ms after the send, ack at "
                f"{(displayed.t_s - t0) * 1000:.2f} ms",
            )
        # A retransmission: the same acks with the original times, nothing else.
        await asyncio.sleep(0.05)
        peer.drain()
        await peer.send(_show(0, 100, specs["whycon"], 7.5))
        again = [f for f in await peer.collect(0.6) if f.kind == "text"]
        acks = [f.msg for f in again if f.msg is not None and f.msg.type == "ack"]
        want = [x.msg for x in (received, displayed) if x is not None]
        r.check(
            "retransmission_reacked_with_original_times",
            len(want) == 2
            and sorted(acks, key=lambda a: a.stage) == sorted(want, key=lambda a: a.stage),
            describe(again),
        )
        r.check("retransmission_no_other_reply", len(again) == len(acks), describe(again))
        # New shows: higher seq, of every kind; a gap in seq is fine.
        ok_kinds = {}
        for seq, cid, key in ((1, 101, "board"), (2, 102, "board2x2"), (9, 109, "blank")):
            await peer.send(_show(seq, cid, specs[key]))
            rx, dx = await self._acks(peer, seq, DISPLAYED_S)
            ok_kinds[key] = rx is not None and dx is not None
        r.check("show_aruco_board_acked", ok_kinds["board"], "DICT_4X4_50, 1 marker")
        r.check("show_rotated_board_acked", ok_kinds["board2x2"], "DICT_4X4_100 2x2, 90 deg")
        r.check("show_blank_acked_after_seq_gap", ok_kinds["blank"], "seq 2 -> 9")
        # A lower seq is stale: ignored without a word.
        await peer.send(_show(5, 105, specs["whycon"]))
        stale = [f for f in await peer.collect(QUIET_S) if f.kind == "text"]
        r.check("stale_show_ignored", not stale, describe(stale))
        # Does not fit: spec_does_not_fit with the seq, no received ack, seq not accepted.
        unfit = specs["unfit"]
        await peer.send(_show(10, 110, unfit))
        replies = [f for f in await peer.collect(0.6) if f.kind == "text"]
        errs = [f.msg for f in replies if f.msg is not None and f.msg.type == "error"]
        acked = [f.msg for f in replies if f.msg is not None and f.msg.type == "ack"]
        r.check(
            "unfit_refused_spec_does_not_fit",
            [(e.code, e.seq) for e in errs] == [("spec_does_not_fit", 10)],
            describe(replies),
        )
        r.check("unfit_no_ack", not acked, describe(replies))
        numbers = re.findall(r"\d+(?:\.\d+)?", errs[0].message) if errs else []
        r.check(
            "unfit_message_names_sizes", len(numbers) >= 4, errs[0].message if errs else "no error"
        )
        await peer.send(_show(10, 110, unfit))
        again = await peer.expect(error_frame(), REPLY_S)
        r.check(
            "unfit_retransmission_refused_again",
            again is not None and again.msg.code == "spec_does_not_fit" and again.msg.seq == 10,
            describe([again]) if again else "no answer",
        )
        # The refused seq was not accepted: the same seq with a spec that fits is new.
        await peer.send(_show(10, 111, specs["whycon"]))
        rx, dx = await self._acks(peer, 10, DISPLAYED_S)
        r.check(
            "refused_seq_not_accepted",
            rx is not None and dx is not None and rx.msg.config_id == 111,
            "seq 10 as config 111 after the refusal",
        )
        return {"last": (10, 111, specs["whycon"], rx, dx), "specs": specs}

    async def _bad_input(self, peer: Peer, state: dict) -> None:
        r = self.r
        seq_spec = {"kind": "hexagon", "side_mm": 10}
        await self._refused_with(
            peer,
            _json(_show(11, 112, seq_spec)),
            "bad_message",
            "unknown_spec_kind_refused",
            seq=11,
        )
        cases = [
            ("bad_json_refused", "{not json", "bad_json"),
            (
                "nan_refused",
                '{"version":1,"type":"ping","ping_id":1,"t1_station_s":NaN}',
                "bad_json",
            ),
            ("not_object_refused", "[1, 2, 3]", "bad_message"),
            ("unknown_type_refused", '{"version":1,"type":"dance"}', "unknown_type"),
            ("missing_type_refused", '{"version":1}', "unknown_type"),
            (
                "other_version_refused",
                '{"version":2,"type":"ping","ping_id":1,"t1_station_s":1}',
                "unsupported_version",
            ),
            (
                "bool_version_refused",
                '{"version":true,"type":"ping","ping_id":1,"t1_station_s":1}',
                "unsupported_version",
            ),
            ("extra_field_refused", _json({**_ping(90, 1.0), "colour": "red"}), "bad_message"),
            ("integer_as_float_refused", _json({**_ping(90, 1.0), "ping_id": 90.0}), "bad_message"),
            ("string_number_refused", _json({**_ping(90, 1.0), "ping_id": "90"}), "bad_message"),
            (
                "missing_field_refused",
                _json({"version": 1, "type": "ping", "ping_id": 91}),
                "bad_message",
            ),
            (
                "ack_to_display_refused",
                _json(
                    {
                        "version": 1,
                        "type": "ack",
                        "seq": 0,
                        "config_id": 100,
                        "stage": "received",
                        "t_display_s": 1.0,
                    }
                ),
                "protocol_violation",
            ),
            ("hello_to_display_refused", self.hello_text, "protocol_violation"),
            (
                "pong_to_display_refused",
                _json(
                    {
                        "version": 1,
                        "type": "pong",
                        "ping_id": 0,
                        "t1_station_s": 1.0,
                        "t2_display_s": 1.0,
                        "t3_display_s": 1.0,
                    }
                ),
                "protocol_violation",
            ),
        ]
        for name, text, code in cases:
            await self._refused_with(peer, text, code, name)
        # The version error names the supported versions.
        await peer.send('{"version":7,"type":"ping","ping_id":1,"t1_station_s":1}')
        f = await peer.expect(error_frame("unsupported_version"), REPLY_S)
        r.check(
            "version_error_names_supported",
            f is not None and "1" in f.msg.message,
            describe([f]) if f else "no answer",
        )
        # An error is never answered.
        await peer.send(
            _json(
                {
                    "version": 1,
                    "type": "error",
                    "code": "internal",
                    "message": "kit test",
                    "seq": None,
                }
            )
        )
        quiet = [x for x in await peer.collect(QUIET_S) if x.kind == "text"]
        r.check("error_not_answered", not quiet, describe(quiet))
        # Too large: too_large (not a close).
        big = _json({**_ping(92, 1.0), "pad": "x" * (MAX_MESSAGE_BYTES + 10)})
        await self._refused_with(peer, big, "too_large", "too_large_refused")
        # A binary frame: bad_message, never parsed, connection kept.
        await peer.send_binary(_json(_ping(93, 1.0)).encode())
        replies = [x for x in await peer.collect(0.6) if x.kind != "binary"]
        pongs = [x for x in replies if x.msg is not None and x.msg.type == "pong"]
        errs = [x for x in replies if x.msg is not None and x.msg.type == "error"]
        r.check("binary_frame_not_parsed", not pongs, describe(replies))
        r.check(
            "binary_frame_refused_bad_message",
            [e.msg.code for e in errs] == ["bad_message"] and peer.closed is None,
            describe(replies),
        )
        # Bad input changed nothing: the last show is re-acked with its original times.
        seq, cid, spec, rx, dx = state["last"]
        peer.drain()
        await peer.send(_show(seq, cid, spec))
        again = [x.msg for x in await peer.collect(0.6) if x.msg is not None]
        want = [x.msg for x in (rx, dx) if x is not None]
        r.check(
            "bad_input_leaves_state_unchanged",
            len(want) == 2
            and sorted(again, key=lambda a: a.stage) == sorted(want, key=lambda a: a.stage),
            f"{len(again)} acks",
        )
        pong = await self._ping(peer)
        r.check(
            "connection_alive_after_bad_input",
            pong is not None and peer.closed is None,
            "a ping is still answered",
        )

    async def _reconnect(self, old: Peer, screen: ScreenGeometry) -> None:
        r = self.r
        await old.close(1001, "station stops")
        t_closed = now()
        peer = await self._connection(15.0)
        r.check(
            "reconnects_after_going_away",
            peer is not None,
            f"after {now() - t_closed:.2f} s" if peer else "no new connection in 15 s",
        )
        if peer is None:
            return
        first = await peer.next(3.0)
        hello = first.msg if first is not None else None
        r.check(
            "hello_first_on_reconnect",
            hello is not None and hello.type == "hello" and hello.display_id == self.display_id,
            describe([first]) if first else "none",
        )
        # Pings and shows are accepted before the welcome.
        f = await self._ping(peer)
        r.check("ping_before_welcome_answered", f is not None, "pong before any welcome")
        specs = specs_for(screen)
        await peer.send(_show(0, 200, specs["board"]))
        rx, dx = await self._acks(peer, 0, DISPLAYED_S)
        r.check(
            "seq_restarts_at_0_on_reconnect",
            rx is not None and dx is not None,
            "seq 0 on the new connection acked received and displayed",
        )
        await peer.send(_welcome(self.display_id))
        await asyncio.sleep(0.1)
        # A permanent refusal: the display must stop, not reconnect.
        await peer.close(4401, "unauthorized: conformance kit")
        late = await self._connection(3.0)
        r.check(
            "no_reconnect_after_4401",
            late is None,
            "reconnected within 3 s" if late else "stayed away for 3 s",
        )
        if late is not None:
            with contextlib.suppress(Exception):
                await late.close(4401, "unauthorized: conformance kit")

    async def _all_valid(self) -> None:
        bad = [f for p in self.peers for f in p.invalid]
        self.r.check(
            "every_message_valid", not bad, [f"{f.error}: {f.text[:120]}" for f in bad[:4]]
        )
        binary = [f for p in self.peers for f in p.frames if f.kind == "binary"]
        self.r.check("text_frames_only", not binary, f"{len(binary)} binary frames")


def _json(obj: dict) -> str:
    import json

    return json.dumps(obj, separators=(",", ":"))


async def run_display_kit(server: KitServer, connect_timeout_s: float = 30.0) -> Report:
    return await DisplayKit(server, connect_timeout_s=connect_timeout_s).run()
