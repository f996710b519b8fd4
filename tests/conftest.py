from pathlib import Path

import pytest

from cli_runner import run_cli

#: Test files that must not run beside each other under pytest-xdist (README's test command, ``--dist
#: loadgroup``) run on one worker, one after the other, as they would without xdist: python-can's
#: udp_multicast binds every bus to its port on all addresses, so buses on different groups still hear each
#: other's frames; and a wheel is built in the tree's build/ folder, which two builds at once break. Every
#: other file runs whole on one worker (its module fixtures are made once).
SERIAL_GROUP = "serial"
SERIAL_MARKS = ("udp_multicast", "multicast_group(", '"wheel"')


def pytest_collection_modifyitems(config, items):
    serial = {}
    for item in items:
        path = Path(str(item.fspath))
        if path not in serial:
            try:
                text = path.read_text(encoding="utf-8")
            except OSError:
                text = ""
            serial[path] = any(mark in text for mark in SERIAL_MARKS)
        item.add_marker(pytest.mark.xdist_group(SERIAL_GROUP if serial[path] else path.stem))


@pytest.fixture
def cli():
    return run_cli
