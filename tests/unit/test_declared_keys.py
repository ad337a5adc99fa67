"""Every service answers exactly the keys the schemas declare for it, with the declared
input schema: a key served but undeclared (missing from docs/keys and the malformed-payload
tests) or declared but never served fails here."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from services.common.config import BusConfig
from services.common.errors import ConfigError
from services.contracts.keys import all_keys
from tests.unit.fakes import FakeBus, FakePub


class RecordingBus(FakeBus):
    """FakeBus that also takes the hand-declared entities the sim uses and records each
    queryable's input schema through the service base's add_query."""

    def __init__(self) -> None:
        super().__init__()
        self.session.declare_subscriber = lambda *_a, **_k: FakePub()  # type: ignore[attr-defined]
        self.session.liveliness = lambda: SimpleNamespace(  # type: ignore[attr-defined]
            declare_subscriber=lambda *_a, **_k: FakePub(),
            declare_token=lambda *_a, **_k: FakePub())


def _service(name: str, tmp_path: Path) -> Any:
    if name == "sim":
        from services.sim.config import SimConfig
        from services.sim.service import SimService
        return SimService(BusConfig(), tmp_path, SimConfig(camera_rate_hz=0.0))
    if name == "perception":
        from services.perception.config import PerceptionConfig
        from services.perception.service import PerceptionService
        return PerceptionService(BusConfig(), tmp_path, PerceptionConfig())
    if name == "force_control":
        from services.force_control.config import ForceControlConfig
        from services.force_control.service import ForceControlService
        return ForceControlService(BusConfig(), tmp_path, ForceControlConfig())
    if name == "affordance":
        from services.affordance.config import AffordanceConfig
        from services.affordance.service import AffordanceService
        return AffordanceService(BusConfig(), tmp_path, AffordanceConfig())
    from services.imitation.config import ImitationConfig
    from services.imitation.service import ImitationService
    return ImitationService(BusConfig(), tmp_path, ImitationConfig())


@pytest.mark.parametrize("name", ["sim", "perception", "force_control", "affordance",
                                  "imitation"])
def test_a_service_answers_exactly_its_declared_keys(name: str, tmp_path: Path) -> None:
    """Handlers are registered against declarations (their schemas come from there): what
    a service serves and what is declared for it are the same set."""
    svc = _service(name, tmp_path)
    svc.bus = RecordingBus()
    try:
        svc.setup()
        # what run() adds to every service
        svc.add_query("health", lambda _r: {}, inline=True)
        svc.add_query("state", svc._state_reply)
        declared = {k.path: k for k in all_keys() if k.service == name and k.kind == "query"}
        assert set(svc.query_paths) == set(declared), (
            f"served, not declared: {sorted(set(svc.query_paths) - set(declared))}; "
            f"declared, not served: {sorted(set(declared) - set(svc.query_paths))}")
        assert len(svc.query_paths) == len(set(svc.query_paths)), "a key served twice"
        with pytest.raises(ConfigError, match=f"{name}/no/such/key"):
            svc.add_query("no/such/key", lambda _r: {})
    finally:
        teardown = getattr(svc, "teardown", None)
        if teardown is not None:
            teardown()
