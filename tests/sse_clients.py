"""Many SSE clients in one process (run as a script by the stream tests).

Usage: python -m tests.sse_clients BASE_URL API_KEY N
Prints "ready" once all N streams are connected; on the stdin line "stop K" it waits (up to
30 s) until every stream holds K detection.located events, then prints one JSON line: per
stream, the sorted event ids of its detection.located events.
"""

from __future__ import annotations

import asyncio
import json
import re
import sys
from urllib.parse import urlsplit

LOCATED = re.compile(rb"id: (\d+)\nevent: detection\.located\n")


async def _stream(host: str, port: int, key: str, buf: bytearray, up: asyncio.Event) -> None:
    """Read one stream's raw bytes into `buf` until cancelled (a cheap reader: each chunk
    the server writes holds whole events, so the raw chunked bytes can be searched)."""
    reader, writer = await asyncio.open_connection(host, port)
    writer.write(
        f"GET /api/v1/events HTTP/1.1\r\nHost: {host}\r\nAuthorization: Bearer {key}\r\n"
        "Accept: text/event-stream\r\n\r\n".encode()
    )
    try:
        while True:
            chunk = await reader.read(262144)
            if not chunk:
                raise SystemExit(f"stream ended: {bytes(buf[:300])!r}")
            buf.extend(chunk)
            if not up.is_set():
                if not buf.startswith(b"HTTP/1.1 200"):
                    raise SystemExit(f"stream refused: {bytes(buf[:300])!r}")
                if b": connected" in buf:
                    up.set()
    finally:
        writer.close()


async def main(base: str, key: str, n: int) -> None:
    """Open n streams, report ready, then report what each received."""
    u = urlsplit(base)
    bufs = [bytearray() for _ in range(n)]
    ups = [asyncio.Event() for _ in range(n)]
    tasks = [
        asyncio.create_task(_stream(u.hostname or "", u.port or 80, key, b, e))
        for b, e in zip(bufs, ups, strict=True)
    ]
    await asyncio.wait_for(asyncio.gather(*(e.wait() for e in ups)), 60)
    print("ready", flush=True)
    line = await asyncio.get_running_loop().run_in_executor(None, sys.stdin.readline)
    want = int(line.split()[1])
    for _ in range(300):
        if all(len(LOCATED.findall(b)) >= want for b in bufs):
            break
        await asyncio.sleep(0.1)
    for t in tasks:
        t.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)
    got = [sorted(int(m) for m in LOCATED.findall(b)) for b in bufs]
    print(json.dumps(got), flush=True)


if __name__ == "__main__":
    asyncio.run(main(sys.argv[1], sys.argv[2], int(sys.argv[3])))
