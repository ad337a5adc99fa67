"""A real stack (router + five services, separate processes) per test module."""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from deploy.compose import Stack
from services.common.bus import Bus
from tests.conftest import free_port


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    data_dir: Path = tmp_path_factory.mktemp("data")
    ns = f"it{uuid.uuid4().hex[:8]}"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    st = Stack(ns, endpoint, data_dir)
    st.start(wait=True, timeout=180)
    try:
        yield st
    finally:
        st.stop()


@pytest.fixture(scope="module")
def bus(stack: Stack) -> Iterator[Bus]:
    with Bus(stack.bus_cfg) as b:
        yield b
