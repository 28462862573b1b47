"""Connection URLs in MAVSDK's and pymavlink's forms."""

from __future__ import annotations

import pytest

from mavlink_bridge.errors import ConnectionUrlError
from mavlink_bridge.interop import mavsdk_url
from mavlink_bridge.transport import Endpoint, LinkKind, parse_url


@pytest.mark.parametrize(
    ("url", "expect"),
    [
        ("udpin://0.0.0.0:14550", Endpoint(LinkKind.UDP_IN, "0.0.0.0", 14550)),
        ("udpin:0.0.0.0:14550", Endpoint(LinkKind.UDP_IN, "0.0.0.0", 14550)),
        ("udp://:14540", Endpoint(LinkKind.UDP_IN, "0.0.0.0", 14540)),
        ("udpout://10.0.0.2:14555", Endpoint(LinkKind.UDP_OUT, "10.0.0.2", 14555)),
        ("udpout:localhost:14555", Endpoint(LinkKind.UDP_OUT, "localhost", 14555)),
        ("tcpout://127.0.0.1:5760", Endpoint(LinkKind.TCP_OUT, "127.0.0.1", 5760)),
        ("tcp:127.0.0.1:5770", Endpoint(LinkKind.TCP_OUT, "127.0.0.1", 5770)),
        ("tcpin://0.0.0.0:5760", Endpoint(LinkKind.TCP_IN, "0.0.0.0", 5760)),
        (
            "serial:///dev/ttyUSB0:57600",
            Endpoint(LinkKind.SERIAL, device="/dev/ttyUSB0", baud=57600),
        ),
        (
            "serial:/dev/ttyACM0:115200",
            Endpoint(LinkKind.SERIAL, device="/dev/ttyACM0", baud=115200),
        ),
        ("/dev/ttyUSB1,921600", Endpoint(LinkKind.SERIAL, device="/dev/ttyUSB1", baud=921600)),
    ],
)
def test_parse(url, expect):
    assert parse_url(url) == expect


@pytest.mark.parametrize(
    "url",
    [
        "",
        "http://x:1",
        "udpin://0.0.0.0",
        "udpout://:14550",
        "udpout://h:0",
        "udpin://h:99999",
        "serial:///dev/ttyUSB0:fast",
        "tcpout://host:port",
    ],
)
def test_bad_urls_name_the_flag_and_the_fix(url):
    with pytest.raises(ConnectionUrlError, match="--connect.*give e.g. udpin://"):
        parse_url(url)


def test_mavsdk_form():
    assert mavsdk_url("udpin:0.0.0.0:14550") == "udpin://0.0.0.0:14550"
    assert mavsdk_url("tcp:127.0.0.1:5760") == "tcpout://127.0.0.1:5760"
    assert mavsdk_url("/dev/ttyUSB0:57600") == "serial:///dev/ttyUSB0:57600"
