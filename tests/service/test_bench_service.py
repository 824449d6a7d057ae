"""``lanenav bench service``'s load generator, against a stand-in server."""

from __future__ import annotations

import asyncio

from service.commands.bench_service import _cell, _load


def test_bench_service_load__counts_the_requests_of_each_connection() -> None:
    async def handler(reader, writer) -> None:
        try:
            while True:
                await reader.readuntil(b"\r\n\r\n")
                writer.write(b"HTTP/1.1 404 Not Found\r\nContent-Length: 2\r\n\r\nno")
                await writer.drain()
        except asyncio.IncompleteReadError:
            writer.close()

    async def run() -> dict:
        server = await asyncio.start_server(handler, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        async with server:
            return await _load(port, b"GET / HTTP/1.1\r\nHost: x\r\n\r\n", 9, 3)

    r = asyncio.run(run())
    assert r["counts"] == {"ok": 0, "overloaded": 0, "other": 9}
    assert len(r["per_connection"]) == 3 and sum(map(len, r["per_connection"])) == 9
    cell = _cell(1, 3, "x", {**r, "stages": [{"model": 1.0}]})
    assert sum(n for n, _ in cell["connections"]) == 9
    p50s = [p for _, p in cell["connections"]]
    assert p50s == sorted(p50s, reverse=True) and all(p > 0 for p in p50s)
