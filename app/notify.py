"""Waiting for a worker without polling: subscribe to a job's pub/sub channel, re-check, then wait.

A short-lived asyncio Redis connection per waiting request: it lives in the request's own event
loop (TestClient and uvicorn differ there) and costs ~0.3 ms, nothing next to the job it waits for.
"""
from __future__ import annotations

import asyncio
from contextlib import asynccontextmanager

import redis.asyncio as aioredis


@asynccontextmanager
async def subscription(redis_url: str, channel: str):
    """Subscribed before the caller re-checks the state, so a message published meanwhile is not missed."""
    client = aioredis.Redis.from_url(redis_url, socket_connect_timeout=2)
    pubsub = client.pubsub()
    try:
        await pubsub.subscribe(channel)
        yield pubsub
    finally:
        await pubsub.aclose()
        await client.aclose()


async def next_message(pubsub, timeout_s: float) -> bytes | None:
    """The next published payload, or None after timeout_s."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while (left := deadline - loop.time()) > 0:
        msg = await pubsub.get_message(ignore_subscribe_messages=True, timeout=min(left, 1.0))
        if msg is not None and msg.get("type") == "message":
            return msg["data"]
    return None
