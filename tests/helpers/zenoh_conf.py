"""Zenoh session config for tests: explicit endpoints, multicast scouting off."""

import json

import zenoh


def zconf(mode: str, listen=(), connect=()) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    c.insert_json5("scouting/multicast/enabled", "false")
    # no /dev/shm/*.zenoh file per session (Zenoh never removes them)
    c.insert_json5("transport/shared_memory/enabled", "false")
    return c
