"""Slow-header clients for bench/slow-clients.sh: COUNT connections to
127.0.0.1:PORT, each sending a request head one header line every PERIOD
seconds (never finishing it), reconnecting when the server closes it, for
DURATION seconds. Prints how many connections were opened and closed by
the server. Loopback only; bounded in time."""

import asyncio
import sys


async def slow_client(port, period, deadline, counts):
    loop = asyncio.get_running_loop()
    while loop.time() < deadline:
        try:
            reader, writer = await asyncio.open_connection("127.0.0.1", port)
        except OSError:
            await asyncio.sleep(0.1)
            continue
        counts["opened"] += 1
        try:
            writer.write(b"GET /healthz HTTP/1.1\r\nHost: bench\r\n")
            await writer.drain()
            while loop.time() < deadline:
                await asyncio.sleep(period)
                writer.write(b"X-Slow: 1\r\n")
                await writer.drain()
                if reader.at_eof():
                    break
        except (ConnectionError, OSError):
            pass
        counts["closed_by_server"] += loop.time() < deadline
        writer.close()


async def main():
    port, count, period, duration = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
    counts = {"opened": 0, "closed_by_server": 0}
    deadline = asyncio.get_running_loop().time() + duration
    await asyncio.gather(*(slow_client(port, period, deadline, counts) for _ in range(count)))
    print(f"slow clients: {count} at a time, {counts['opened']} connections opened, "
          f"{counts['closed_by_server']} closed by the server")


asyncio.run(main())
