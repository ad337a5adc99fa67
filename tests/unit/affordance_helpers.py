"""An affordance service set up without a bus, and a way to call its handlers directly."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

from services.affordance.config import AffordanceConfig
from services.affordance.service import AffordanceService
from services.common.config import BusConfig
from tests.unit.fakes import FakeBus


def make_service(tmp_path: Path) -> AffordanceService:
    svc = AffordanceService(BusConfig(), tmp_path, AffordanceConfig())
    svc.bus = FakeBus()  # type: ignore[assignment]
    svc.setup()
    return svc


def call(handler: Any, schema: Any, msg: dict) -> dict:
    return handler(SimpleNamespace(payload=schema.validate(msg)))
