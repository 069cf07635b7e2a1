"""The conformance kit against a station: plays a display, checks PROTOCOL.md.

Connects to the station's display socket as a display would (and as several
misbehaving ones), checks the station's side of every rule: welcome, the ping
schedule, seq per connection, retransmission, moving on after
``spec_does_not_fit``, the error answers, the close codes. The station must
be sending shows (``dynmarker-station serve --cycle``, or a landing).
The kit's display clock runs 1000 s ahead of its monotonic clock.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from urllib.parse import parse_qsl, urlencode, urlparse, urlunparse

from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from dynmarker.bench.conformance_peer import Frame, Peer, describe, error_frame, of_type
from dynmarker.bench.conformance_report import Report

CLOCK_OFFSET_S = 1000.0
SCREEN = {"width_px": 1280, "height_px": 720, "px_per_mm": 4.0}
REPLY_S = 1.5
SHOW_S = 20.0  # a cycling station sends a show at least this often


def display_now() -> float:
    return time.monotonic() + CLOCK_OFFSET_S


def _hello(display_id: str, version: int = 1, **extra) -> str:
    msg = {
        "version": version,
        "type": "hello",
        "display_id": display_id,
        "agent": "headless",
        "screen": SCREEN,
        "refresh_hz": 60.0,
        **extra,
    }
    return json.dumps(msg)


def _ack(seq: int, config_id: int, stage: str) -> str:
    return json.dumps(
        {
            "version": 1,
            "type": "ack",
            "seq": seq,
            "config_id": config_id,
            "stage": stage,
            "t_display_s": display_now(),
        }
    )


class StationPeer:
    """A websockets client connection wrapped as a Peer; answers pings when ``auto_pong``."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.auto_pong = True
        self.peer: Peer | None = None
        self.open_error: str | None = None
        self._ws = None
        self._reader: asyncio.Task | None = None

    async def open(self) -> StationPeer:
        try:
            self._ws = await connect(
                self.url,
                open_timeout=5,
                max_size=4 * 1024 * 1024,
                compression=None,
                ping_interval=None,
            )
        except Exception as exc:  # refused upgrade, connection refused, bad URL
            self.open_error = f"{type(exc).__name__}: {exc}"
            return self
        ws = self._ws

        async def close(code: int, reason: str) -> None:
            await ws.close(code, reason)

        self.peer = Peer(ws.send, ws.send, close)
        self._reader = asyncio.create_task(self._read())
        return self

    async def _read(self) -> None:
        assert self._ws is not None and self.peer is not None
        try:
            async for data in self._ws:
                if isinstance(data, bytes):
                    self.peer.deliver_binary()
                    continue
                t2 = display_now()
                self.peer.deliver_text(data)
                m = self.peer.frames[-1].msg
                if self.auto_pong and m is not None and m.type == "ping":
                    pong = {
                        "version": 1,
                        "type": "pong",
                        "ping_id": m.ping_id,
                        "t1_station_s": m.t1_station_s,
                        "t2_display_s": t2,
                        "t3_display_s": display_now(),
                    }
                    with contextlib.suppress(ConnectionClosed):
                        await self._ws.send(json.dumps(pong))
        except ConnectionClosed:
            pass
        finally:
            rcvd = self._ws.protocol.close_rcvd
            self.peer.deliver_close(
                None if rcvd is None else rcvd.code, "" if rcvd is None else rcvd.reason
            )

    async def close(self) -> None:
        if self._ws is not None:
            with contextlib.suppress(Exception):
                await self._ws.close()
        if self._reader is not None:
            with contextlib.suppress(BaseException):
                await asyncio.wait_for(self._reader, 5.0)


def _with_token(url: str, token: str | None) -> str:
    u = urlparse(url)
    q = [(k, v) for k, v in parse_qsl(u.query) if k != "token"]
    if token is not None:
        q.append(("token", token))
    return urlunparse(u._replace(query=urlencode(q)))


class StationKit:
    def __init__(self, url: str) -> None:
        self.url = url
        self.r = Report()
        self.peers: list[StationPeer] = []

    async def _open(self, url: str | None = None) -> StationPeer:
        sp = await StationPeer(url or self.url).open()
        self.peers.append(sp)
        return sp

    async def _refused(self, p: Peer, text: str, code: str, name: str, seq=None) -> None:
        await p.send(text)
        f = await p.expect(error_frame(), REPLY_S)
        ok = f is not None and f.msg.code == code and (seq is None or f.msg.seq == seq)
        self.r.check(name, ok, describe([f]) if f else "no error")

    async def run(self) -> Report:
        r = self.r
        a = await self._open()
        r.check("accepts_display_socket", a.peer is not None, a.open_error or self.url)
        if a.peer is None:
            return r
        show = await self._session(a)
        await self._bad_input(a, show)
        await self._binary(a)
        await self._reconnect()
        await asyncio.gather(self._no_pong(), self._no_hello(), self._oversized_before_hello())
        await self._token()
        await self._version()
        bad = [f for sp in self.peers if sp.peer for f in sp.peer.invalid]
        r.check("every_message_valid", not bad, [f"{f.error}: {f.text[:100]}" for f in bad[:4]])
        for sp in self.peers:
            await sp.close()
        return r

    async def _session(self, a: StationPeer) -> Frame | None:
        r, p = self.r, a.peer
        assert p is not None
        await p.send(_hello("kit-display"))
        w = await p.expect(of_type("welcome"), REPLY_S)
        r.check("welcome_after_hello", w is not None, describe(p.frames[-2:]))
        r.check(
            "welcome_echoes_display_id",
            w is not None and w.msg.display_id == "kit-display",
            describe([w]) if w else "none",
        )
        t_w = w.t_s if w else time.monotonic()
        pings = []
        deadline = t_w + 0.6
        while (left := deadline - time.monotonic()) > 0:
            f = await p.expect(of_type("ping"), left)
            if f is None:
                break
            pings.append(f)
        r.check(
            "ping_burst_after_welcome",
            len(pings) >= 3,
            f"{len(pings)} pings within 0.6 s of the welcome",
        )
        ids = [f.msg.ping_id for f in pings]
        r.check("ping_ids_increase", ids == sorted(set(ids)) and bool(ids), f"{ids}")
        await p.send(_hello("kit-display"))
        again = await p.expect(of_type("welcome"), REPLY_S)
        r.check("repeated_hello_welcomed_again", again is not None, "identical hello")
        await self._refused(
            p, _hello("someone-else"), "protocol_violation", "second_different_hello_refused"
        )
        f = await p.expect(of_type("ping"), 2.5)
        r.check("session_kept_after_second_hello", f is not None, "pings go on")
        # Shows: do not ack the first one, and watch the retransmissions.
        first = await p.expect(of_type("show"), SHOW_S)
        r.check(
            "show_arrives",
            first is not None,
            describe([first]) if first else f"none within {SHOW_S:g} s: is it cycling?",
        )
        if first is None:
            return None
        r.check("first_seq_is_0", first.msg.seq == 0, f"seq {first.msg.seq}")
        s = first.msg

        # Its transmissions so far (some may have come while the kit awaited pings), and
        # more until there are three: the first gaps are 0.25 s and 0.5 s.
        def sent() -> list[Frame]:
            return [f for f in p.frames if of_type("show", seq=s.seq)(f)]

        deadline = time.monotonic() + 4.0
        while len(sent()) < 3 and (left := deadline - time.monotonic()) > 0:
            await p.expect(of_type("show", seq=s.seq), left)
        all_sent = sent()
        first, resent = all_sent[0], all_sent[1:]
        gaps = [b.t_s - a_.t_s for a_, b in zip(all_sent, all_sent[1:], strict=False)]
        r.check(
            "unacked_show_retransmitted",
            bool(resent) and 0.15 <= gaps[0] <= 0.6,
            f"gaps {[round(g, 3) for g in gaps]}",
        )
        r.check(
            "retransmission_backoff_doubles",
            len(gaps) >= 2 and gaps[1] >= 1.5 * gaps[0],
            f"gaps {[round(g, 3) for g in gaps]}",
        )
        r.check("retransmission_keeps_t0", all(f.msg == s for f in resent), "identical show")
        await p.send(_ack(s.seq, s.config_id + 1, "received"))
        f = await p.expect(error_frame(), REPLY_S)
        r.check(
            "ack_wrong_config_refused",
            f is not None and f.msg.code == "protocol_violation" and f.msg.seq == s.seq,
            describe([f]) if f else "no error",
        )
        await p.send(_ack(s.seq, s.config_id, "received"))
        t_rx = time.monotonic()
        f = await p.expect(of_type("show", seq=s.seq), 1.5)
        dt = None if f is None else f.t_s - t_rx
        r.check(
            "retransmitted_after_received_without_displayed",
            dt is not None and 0.3 <= dt <= 1.2,
            f"{dt} s after the received ack",
        )
        await p.send(_ack(s.seq, s.config_id, "displayed"))
        t_dx = time.monotonic()
        nxt = await p.expect(of_type("show"), SHOW_S)
        more = [x for x in p.frames if x.t_s > t_dx + 0.05 and of_type("show", seq=s.seq)(x)]
        r.check("no_retransmission_after_displayed", not more, f"{len(more)} resent")
        r.check(
            "next_show_higher_seq",
            nxt is not None and nxt.msg.seq > s.seq,
            describe([nxt]) if nxt else "no next show",
        )
        if nxt is None:
            return first
        # Refuse it as a display whose screen it does not fit: the station must move on.
        n = nxt.msg
        await p.send(
            json.dumps(
                {
                    "version": 1,
                    "type": "error",
                    "code": "spec_does_not_fit",
                    "message": "kit: 10 x 10 mm needed, 5 x 5 mm screen",
                    "seq": n.seq,
                }
            )
        )
        t_refused = time.monotonic()
        later = await p.expect(of_type("show"), 8.0)
        dt = None if later is None else later.t_s - t_refused
        r.check(
            "refused_show_not_retransmitted",
            later is None or later.msg.seq != n.seq,
            describe([later]) if later else "nothing",
        )
        r.check(
            "moves_on_after_spec_does_not_fit",
            dt is not None and dt < 5.0 and later.msg.seq > n.seq,
            f"next show {dt} s after the refusal",
        )
        if later is not None:
            m = later.msg
            await p.send(_ack(m.seq, m.config_id, "received"))
            await p.send(_ack(m.seq, m.config_id, "displayed"))
        return later or nxt

    async def _bad_input(self, a: StationPeer, show: Frame | None) -> None:
        p = a.peer
        assert p is not None
        ping = json.dumps({"version": 1, "type": "ping", "ping_id": 1, "t1_station_s": 1.0})
        cases = [
            ("bad_json_refused", "{not json", "bad_json"),
            ("unknown_type_refused", '{"version":1,"type":"dance"}', "unknown_type"),
            ("other_version_refused", '{"version":2,"type":"ack"}', "unsupported_version"),
            ("extra_field_refused", _ack(0, 0, "received")[:-1] + ',"x":1}', "bad_message"),
            ("ack_unsent_seq_refused", _ack(10**9, 1, "received"), "protocol_violation"),
            ("ping_to_station_refused", ping, "protocol_violation"),
            (
                "welcome_to_station_refused",
                json.dumps({"version": 1, "type": "welcome", "session_id": "x", "display_id": "x"}),
                "protocol_violation",
            ),
        ]
        if show is not None:
            cases.append(("show_to_station_refused", show.text, "protocol_violation"))
        for name, text, code in cases:
            await self._refused(p, text, code, name)
        # A pong for a ping never sent: ignored, not an error (PROTOCOL.md section 3).
        unsent = {
            "version": 1,
            "type": "pong",
            "ping_id": 10**9,
            "t1_station_s": 1.0,
            "t2_display_s": 1.0,
            "t3_display_s": 1.0,
        }
        await p.send(json.dumps(unsent))
        f = await p.expect(error_frame(), 0.6)
        self.r.check(
            "pong_unsent_ping_ignored",
            f is None and p.closed is None,
            describe([f]) if f else "no error",
        )
        # A pong that changes t1: wait for a ping without answering it.
        a.auto_pong = False
        f = await p.expect(of_type("ping"), 2.5)
        if f is not None:
            m = f.msg
            await self._refused(
                p,
                json.dumps(
                    {
                        "version": 1,
                        "type": "pong",
                        "ping_id": m.ping_id,
                        "t1_station_s": m.t1_station_s + 1.0,
                        "t2_display_s": 1.0,
                        "t3_display_s": 1.0,
                    }
                ),
                "protocol_violation",
                "pong_changed_t1_refused",
            )
        else:
            self.r.check("pong_changed_t1_refused", False, "no ping to answer")
        a.auto_pong = True
        await p.send(
            json.dumps(
                {"version": 1, "type": "error", "code": "internal", "message": "kit", "seq": None}
            )
        )
        f = await p.expect(error_frame(), 0.6)
        self.r.check("error_not_answered", f is None, describe([f]) if f else "")
        f = await p.expect(of_type("ping"), 2.5)
        self.r.check("session_alive_after_bad_input", f is not None and p.closed is None, "")

    async def _binary(self, a: StationPeer) -> None:
        p = a.peer
        assert p is not None
        await p.send_binary(b'{"version":1}')
        f = await p.expect(lambda f: f.kind == "close", 3.0)
        self.r.check(
            "binary_frame_closed_1003",
            f is not None and f.close_code == 1003,
            describe([f]) if f else "not closed",
        )

    async def _reconnect(self) -> None:
        r = self.r
        b = await self._open()
        if b.peer is None:
            r.check("reconnect_resends_current_config", False, b.open_error)
            return
        p = b.peer
        await p.send(_hello("kit-display"))
        s = await p.expect(of_type("show"), 5.0)
        r.check(
            "reconnect_resends_current_config",
            s is not None,
            describe([s]) if s else "no show within 5 s of the hello",
        )
        r.check(
            "seq_restarts_at_0_on_reconnect",
            s is not None and s.msg.seq == 0,
            f"seq {s.msg.seq}" if s else "none",
        )
        if s is not None:
            await p.send(_ack(s.msg.seq, s.msg.config_id, "received"))
            await p.send(_ack(s.msg.seq, s.msg.config_id, "displayed"))
        c = await self._open()
        if c.peer is not None:
            await c.peer.send(_hello("kit-display"))
            err = await c.peer.expect(error_frame(), REPLY_S)
            closed = await c.peer.expect(lambda f: f.kind == "close", 3.0)
            r.check(
                "duplicate_display_refused_4409",
                err is not None
                and err.msg.code == "duplicate_display"
                and closed is not None
                and closed.close_code == 4409,
                describe([err, closed] if err else [closed]),
            )
        await b.close()

    async def _no_pong(self) -> None:
        d = await self._open()
        if d.peer is None:
            self.r.check("no_pong_closed_4408", False, d.open_error)
            return
        d.auto_pong = False
        t0 = time.monotonic()
        await d.peer.send(_hello("kit-silent"))
        f = await d.peer.expect(lambda f: f.kind == "close", 12.0)
        dt = time.monotonic() - t0
        self.r.check(
            "no_pong_closed_4408",
            f is not None and f.close_code == 4408 and 4.0 <= dt <= 8.0,
            f"{describe([f]) if f else 'open'} after {dt:.1f} s",
        )

    async def _no_hello(self) -> None:
        e = await self._open()
        if e.peer is None:
            self.r.check("no_hello_closed_4408", False, e.open_error)
            return
        t0 = time.monotonic()
        f = await e.peer.expect(lambda f: f.kind == "close", 15.0)
        dt = time.monotonic() - t0
        self.r.check(
            "no_hello_closed_4408",
            f is not None and f.close_code == 4408 and dt <= 11.0,
            f"{describe([f]) if f else 'open'} after {dt:.1f} s",
        )

    async def _oversized_before_hello(self) -> None:
        g = await self._open()
        if g.peer is None:
            self.r.check("oversized_before_hello_closed_1009", False, g.open_error)
            return
        await g.peer.send(_hello("kit-big")[:-1] + ',"pad":"' + "x" * 5000 + '"}')
        f = await g.peer.expect(lambda f: f.kind == "close", 3.0)
        self.r.check(
            "oversized_before_hello_closed_1009",
            f is not None and f.close_code == 1009,
            describe([f]) if f else "not closed",
        )

    async def _token(self) -> None:
        token = dict(parse_qsl(urlparse(self.url).query)).get("token")
        if not token:
            self.r.skip("wrong_token_refused_4401", "the URL carries no token: station is open")
            return
        w = await self._open(_with_token(self.url, token + "x"))
        if w.peer is None:
            self.r.check("wrong_token_refused_4401", False, w.open_error)
            return
        await w.peer.send(_hello("kit-wrong-token"))
        f = await w.peer.expect(lambda f: f.kind == "close", 3.0)
        self.r.check(
            "wrong_token_refused_4401",
            f is not None and f.close_code == 4401,
            describe([f]) if f else "not closed",
        )

    async def _version(self) -> None:
        v = await self._open()
        if v.peer is None:
            self.r.check("unsupported_version_hello_refused", False, v.open_error)
            return
        p = v.peer
        await p.send(_hello("kit-v2", version=2))
        f = await p.expect(error_frame(), REPLY_S)
        self.r.check(
            "unsupported_version_hello_refused",
            f is not None and f.msg.code == "unsupported_version" and "1" in f.msg.message,
            describe([f]) if f else "no error",
        )
        await p.send(_hello("kit-v1"))
        w = await p.expect(of_type("welcome"), REPLY_S)
        self.r.check("hello_may_be_retried_with_version_1", w is not None, "")
        await v.close()


async def run_station_kit(url: str) -> Report:
    return await StationKit(url).run()
