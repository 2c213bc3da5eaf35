"""`--to` parsing: the forms, the defaults on 127.0.0.1, and a non-local address refused
unless asked for."""

from __future__ import annotations

import pytest

from rig.errors import RigError
from rig.stream.destinations import Destination, parse_destination, parse_destinations
from rig.stream.protocol import DEFAULT_PORT
from rig.stream.vmc import VMC_DEFAULT_PORT


@pytest.mark.parametrize(
    ("text", "kind", "host", "port"),
    [
        ("blender", "stream", "127.0.0.1", DEFAULT_PORT),
        ("tcp://127.0.0.1:4000", "stream", "127.0.0.1", 4000),
        ("tcp://:4001", "stream", "127.0.0.1", 4001),
        ("vmc", "vmc", "127.0.0.1", VMC_DEFAULT_PORT),
        ("vmc://localhost", "vmc", "localhost", VMC_DEFAULT_PORT),
        ("VMC://127.0.0.1:39540", "vmc", "127.0.0.1", 39540),
        ("vmc://[::1]:39541", "vmc", "::1", 39541),
    ],
)
def test_forms(text, kind, host, port):
    assert parse_destination(text) == Destination(kind, host, port, text)


def test_default_is_our_stream_on_loopback():
    assert parse_destinations([]) == [Destination("stream", "127.0.0.1", DEFAULT_PORT, "blender")]


@pytest.mark.parametrize("text", ["vmc://192.168.1.20:39539", "tcp://0.0.0.0:39571"])
def test_non_local_needs_allow_remote(text):
    with pytest.raises(RigError, match="--allow-remote") as err:
        parse_destination(text)
    assert text in str(err.value)
    assert parse_destination(text, allow_remote=True).text == text


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("udp://127.0.0.1:1", "unknown scheme"),
        ("maya", "not a destination"),
        ("vmc://127.0.0.1:http", "not a number"),
        ("vmc://127.0.0.1:70000", "1 .. 65535"),
        ("vmc://no-such-host.invalid", "cannot resolve"),
    ],
)
def test_bad_destinations_say_what_is_wrong(text, words):
    with pytest.raises(RigError, match=words):
        parse_destination(text)


def test_the_same_destination_twice_is_an_error():
    with pytest.raises(RigError, match="same destination"):
        parse_destinations(["blender", f"tcp://127.0.0.1:{DEFAULT_PORT}"])
