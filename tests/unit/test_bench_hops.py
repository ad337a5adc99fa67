"""bench.hops measures a round trip over both links, and stops its echo process."""

from __future__ import annotations

import pytest

from bench.hops import result_doc, round_trips


@pytest.mark.timeout(120)
def test_round_trips_over_the_router_and_a_direct_peer_link() -> None:
    out = {"repeats": [{link: round_trips(link, 40) for link in ("router", "peer")}]}
    for link in ("router", "peer"):
        r = out["repeats"][0][link]
        assert r["unanswered"] == 0 and 0 < r["median_us"] <= r["p90_us"], r
    doc = result_doc(out, "python -m bench.hops --n 40 --repeat 1")
    assert [len(f["per_seed"]) for f in doc["figures"]] == [1, 1, 1, 1]
