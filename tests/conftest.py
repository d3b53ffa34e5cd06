"""Shared fixtures: where the shared data lives, and a real JACK dummy server for audio tests."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def shared_root() -> Path:
    """../shared beside the repo (CI and developers have it; users' clones do not)."""
    return Path(os.environ.get("CHOREO_SHARED", REPO.parent / "shared"))


def shared_path(*parts: str) -> Path:
    """A path under the shared data, or skip the test with the reason."""
    path = shared_root().joinpath(*parts)
    if not path.exists():
        pytest.skip(f"needs the shared data at {path} (not part of a user's clone)")
    return path


@pytest.fixture(scope="session")
def jack_server():
    """The dummy jackd that tools/with-services.sh started, or one of our own."""
    if shutil.which("jackd") is None:
        pytest.skip("jackd not installed (apt-get install --no-install-recommends jackd2)")
    from realtime.jackd import JackServer

    name = os.environ.get("JACK_DEFAULT_SERVER")
    if name:
        server = JackServer(name=name)
        if os.system(f"jack_wait -s {name} -c >/dev/null 2>&1") == 0:
            server.activate()
            yield server
            return
    server = JackServer().start()
    server.activate()  # capture processes inherit the environment
    yield server
    server.stop()
