"""affordance service: maps the contract's keys to the store, the detector and the lookup table.

Learners (a handle detector plus its lookup table) are named, so the scaffolded and the
self-explored ones live side by side; each is persisted on training and reloaded in setup().
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from services.affordance import detector as det
from services.affordance import shape
from services.affordance.config import AffordanceConfig
from services.affordance.effects_store import FILE_NAME as EFFECTS_FILE
from services.affordance.effects_store import EffectStore
from services.affordance.lookup import LookupEntry, LookupTable
from services.affordance.store import Experience, ExperienceStore
from services.common.errors import BadRequest, Impossible, NotReady
from services.common.service import Request, Service
from services.contracts.keys import affordance as S
from services.contracts.state import FEATURES
from services.models.effects import EffectModel


@dataclass
class Learner:
    detector: shape.Detector
    lookup: LookupTable
    info: dict

    def to_dict(self) -> dict:
        return {"detector": self.detector.to_dict(), "lookup": self.lookup.to_dict(),
                "info": self.info}

    @classmethod
    def from_dict(cls, d: dict) -> Learner:
        return cls(shape.load(d["detector"]),
                   LookupTable.from_dict(d["lookup"]), dict(d.get("info", {})))


def _detector_params(d: shape.Detector) -> dict:
    """What a train reply shows of a detector's parameters, by kind."""
    if isinstance(d, det.HandleDetector):
        return {"p_h": d.p_h, "p_b": d.p_b, "delta_m": d.delta_m, "bins": d.bins}
    return {"weights": d.weights_by_feature()}


def _str_list(value: list | None, field: str, choices: tuple[str, ...] | None = None
              ) -> list[str] | None:
    if value is None:
        return None
    for k, v in enumerate(value):
        if not isinstance(v, str):
            raise BadRequest(f"expected a string, got {type(v).__name__}", f"{field}[{k}]")
        if choices is not None and v not in choices:
            raise BadRequest(f"must be one of {list(choices)}, got {v!r}", f"{field}[{k}]")
    return list(value)


class AffordanceService(Service):
    name = "affordance"
    config: AffordanceConfig

    def setup(self) -> None:
        self.store = ExperienceStore(self.data_dir / self.config.db_name)
        self.learners: dict[str, Learner] = {}
        for lname, body in self.store.learners().items():
            try:
                self.learners[lname] = Learner.from_dict(body)
            except (KeyError, TypeError, ValueError) as exc:  # a damaged row: keep serving
                self.log.error("learner %s could not be loaded: %s", lname, exc)
        self.log.info("store %s: %d experiences, learners %s", self.store.path,
                      self.store.counts()["total"], sorted(self.learners))
        self.add_query("experience/add", self._q_experience_add)
        self.add_query("experiences", self._q_experiences)
        self.add_query("experience/get", self._q_experience_get)
        self.add_query("train", self._q_train)
        self.add_query("classify", self._q_classify)
        self.add_query("lookup", self._q_lookup)
        # each classification also goes out as a sample, for viewers and recordings
        self.classified_pub = self.publisher("classified", express=False)
        self._setup_effects()

    # ---- experiences ----------------------------------------------------------------------
    def _q_experience_add(self, req: Request) -> dict:
        p = req.payload
        voxels = p["voxels"]
        if len(voxels) == 0:
            raise BadRequest("no voxels", "voxels")
        if len(p["trajectory"]) == 0:
            raise BadRequest("empty trajectory", "trajectory")
        if not p["object"]:
            raise BadRequest("empty object name", "object")
        cfg = self.config
        contacted = det.contacted_voxels(voxels, p["touch_points"], cfg.touch_radius_m,
                                         p.get("viewpoint"), cfg.occlusion_m, cfg.ray_m)
        region = det.touch_region(voxels, contacted, p["center"], self.config.voxel_m)
        exp = Experience(
            kind=p["kind"], object=p["object"], voxels=voxels, center=p["center"],
            touch_points=p["touch_points"], trajectory=p["trajectory"], success=p["success"],
            contacted=contacted, orientation_deg=p["orientation_deg"],
            meta=dict(p["meta"] or {}, viewpoint=p.get("viewpoint")),
            region_offset=region.offset if region is not None else np.zeros(3),
            region_n=region.n if region is not None else 0,
        )
        exp_id = self.store.add(exp)  # committed before the reply leaves
        return {"id": exp_id, "contacted": int(len(contacted)),
                "region_offset": np.asarray(exp.region_offset, dtype=np.float64),
                "region_n": exp.region_n}

    def _q_experiences(self, req: Request) -> dict:
        p = req.payload
        rows = self.store.list([p["kind"]] if p["kind"] else None,
                               [p["object"]] if p["object"] else None)
        return {"experiences": rows}

    def _q_experience_get(self, req: Request) -> dict:
        exp = self.store.get(req.payload["id"])
        if exp is None:
            raise Impossible(f"no experience {req.payload['id']}", "id")
        return exp.to_dict()

    # ---- learning -------------------------------------------------------------------------
    def _q_train(self, req: Request) -> dict:
        p = req.payload
        cfg = self.config
        lname = p["learner"]
        if not lname:
            raise BadRequest("empty learner name", "learner")
        kinds = _str_list(p["kinds"], "kinds", S.KINDS) or ["guided"]
        objects = _str_list(p["objects"], "objects")
        exps = [e for e in self.store.load(kinds, objects, success=True) if len(e.contacted)]
        if not exps:
            cmd = "scaffold run guided-grasp" if "guided" in kinds else "an exploration stage"
            raise NotReady(f"no successful {'/'.join(kinds)} experience with contacts"
                           f"{' for ' + ', '.join(objects) if objects else ''}: run {cmd}",
                           "kinds")
        kind = p["detector"] or cfg.detector
        smooth = cfg.smooth_m if p["smooth_m"] is None else p["smooth_m"]
        rule = p["tau_rule"] or cfg.tau_rule
        samples = []
        for e in exps:
            mask = np.zeros(len(e.voxels), dtype=bool)
            mask[e.contacted] = True
            samples.append(shape.ShapeSample(e.voxels, mask, e.center))
        try:
            if kind == "shape":
                detector: shape.Detector = shape.train_shape(samples, p["tau"], rule, smooth)
            else:
                detector = det.train(
                    [det.TrainingSample(s.voxels, s.contacted) for s in samples],
                    p["delta_m"] or cfg.delta_m, p["bins"] or cfg.bins, p["tau"], rule, smooth)
        except ValueError as exc:
            raise Impossible(str(exc), "detector" if kind == "shape" else "delta_m") from exc
        lookup = LookupTable()
        for e in exps:
            key, source = self._training_key(detector, e)
            lookup.add(LookupEntry(int(e.id or 0), e.object, e.orientation_deg, key,
                                   np.asarray(e.trajectory, dtype=np.float64), source))
        info = {"kinds": kinds, "objects": objects, "experience_ids": [e.id for e in exps],
                "trained_at": time.time(),
                "key_rule": "training key = centroid offset of the detected handle region that"
                            " holds most contacted voxels; the touch region if none does"}
        learner = Learner(detector, lookup, info)
        self.store.put_learner(lname, learner.to_dict())
        self.learners[lname] = learner
        return {"learner": lname, "detector": detector.kind, **_detector_params(detector),
                "tau": detector.tau, "tau_rule": detector.tau_rule,
                "smooth_m": detector.smooth_m, "n_experiences": detector.n_experiences,
                "n_handle_voxels": detector.n_handle_voxels,
                "n_body_voxels": detector.n_body_voxels, "n_lookup": len(lookup),
                **detector.metrics}

    def _training_key(self, detector: shape.Detector, e: Experience) -> tuple[np.ndarray,
                                                                                  str]:
        """The key a later classification of the same view would produce (see key_rule)."""
        handle, _ = detector.classify(e.voxels, center=e.center)
        label, regs = det.regions(e.voxels, handle, e.center, self.config.voxel_m,
                                  self.config.min_region_voxels)
        best = det.touched_region(label, e.contacted)
        if best is not None:
            return regs[best].offset, "handle"
        return np.asarray(e.region_offset, dtype=np.float64), "touch"

    def _learner(self, name: str) -> Learner:
        learner = self.learners.get(name)
        if learner is None:
            raise NotReady(f"no trained detector {name!r}"
                           f" (have {sorted(self.learners) or 'none'}): run scaffold run"
                           " train-handles", "learner")
        return learner

    def _q_classify(self, req: Request) -> dict:
        p = req.payload
        learner = self._learner(p["learner"])
        voxels = p["voxels"]
        if len(voxels) == 0:
            raise BadRequest("no voxels", "voxels")
        tau = learner.detector.tau if p["tau"] is None else p["tau"]
        handle, score = learner.detector.classify(voxels, tau, center=p["center"])
        label, regs = det.regions(voxels, handle, p["center"], self.config.voxel_m,
                                  self.config.min_region_voxels)
        reply = {"handle": handle.astype(np.uint8), "score": score, "tau": float(tau),
                 "regions": [r.to_dict() for r in regs], "region": label}
        self.classified_pub.put({"learner": p["learner"], "voxels": voxels,
                                 "center": p["center"], **reply})
        return reply

    def _q_lookup(self, req: Request) -> dict:
        p = req.payload
        learner = self._learner(p["learner"])
        if not len(learner.lookup):
            raise Impossible(f"learner {p['learner']!r} has no lookup entries", "learner")
        exclude = p["exclude"] or []
        for k, x in enumerate(exclude):
            if isinstance(x, bool) or not isinstance(x, int):
                raise BadRequest(f"expected an experience id, got {x!r}", f"exclude[{k}]")
        try:
            entry, dist = learner.lookup.nearest(p["offset"], exclude)
        except ValueError as exc:
            raise Impossible(str(exc), "exclude") from exc
        return {"experience_id": entry.experience_id, "key": entry.key, "distance_m": dist,
                "trajectory": entry.trajectory, "object": entry.object,
                "orientation_deg": entry.orientation_deg, "key_source": entry.key_source}

    # ---- effects (Eq. 4) ------------------------------------------------------------------
    def _setup_effects(self) -> None:
        self.effects = EffectStore(self.data_dir / EFFECTS_FILE)
        self.effect_model: EffectModel | None = None
        self.effect_version = 0
        self.effect_info: dict = {}
        latest = self.effects.latest_model()
        if latest is not None:
            try:
                self.effect_model = EffectModel.from_dict(latest[1]["model"])
                self.effect_version = latest[0]
                self.effect_info = dict(latest[1].get("info", {}))
            except (BadRequest, KeyError, TypeError) as exc:  # a damaged row: keep serving
                self.log.error("effect model v%d could not be loaded: %s", latest[0], exc)
        self.add_query("effect/add", self._q_effect_add)
        self.add_query("effect/train", self._q_effect_train)
        self.add_query("effect/model", self._q_effect_model)
        self.add_query("effect/predict", self._q_effect_predict)

    def _q_effect_add(self, req: Request) -> dict:
        p = req.payload
        if not p["object"]:
            raise BadRequest("empty object name", "object")
        for name in ("f0", "f1"):
            if p[name][0] not in (0.0, 1.0):
                raise BadRequest(f"{FEATURES[0]} must be 0 or 1, got {p[name][0]}", name)
        return {"id": self.effects.add(p["behavior"], p["object"], p["f0"], p["rho_f"],
                                       p["f1"], p["meta"])}

    def _q_effect_train(self, req: Request) -> dict:
        p = req.payload
        data = self.effects.load()
        beh = data["behavior"]
        n_by = {b: int((beh == b).sum()) for b in sorted(set(beh.tolist()))}
        if not any(n >= EffectModel.MIN_SAMPLES for n in n_by.values()):
            raise NotReady(f"need >= {EffectModel.MIN_SAMPLES} effect experiences of a"
                           f" behaviour (have {n_by or 'none'}): run scaffold run explore",
                           "behavior")
        rng = np.random.default_rng(p["seed"])
        test = np.zeros(len(beh), dtype=bool)
        for b, n in n_by.items():  # hold out per behaviour, keeping enough to fit
            k = int(round(p["holdout"] * n))
            if n - k >= EffectModel.MIN_SAMPLES and k > 0:
                test[rng.permutation(np.flatnonzero(beh == b))[:k]] = True
        cols = (data["f0"], beh, data["rho_f"], data["f1"])
        metrics: dict = {}
        if test.any():
            held = EffectModel().fit(*(c[~test] for c in cols))
            metrics = held.evaluate(*(c[test] for c in cols))
        model = EffectModel().fit(*cols)  # the served model learns from every sample
        info = {"n": int(len(beh)), "n_by_behavior": n_by, "metrics": metrics,
                "holdout": p["holdout"], "seed": p["seed"], "trained_at": time.time(),
                "model_kind": "kernel ridge (basis + RBF), leave-one-out hyper-parameters;"
                              " held / not held split by the finger sensors"}
        version = self.effects.put_model({"model": model.to_dict(), "info": info})
        self.effect_model, self.effect_version, self.effect_info = model, version, info
        return {"n": info["n"], "n_by_behavior": n_by, "metrics": metrics, "version": version,
                "behaviors": model.behaviors}

    def _trained(self) -> EffectModel:
        if self.effect_model is None:
            raise NotReady("no effect model yet: run scaffold run explore (it trains one)",
                           "version")
        return self.effect_model

    def _q_effect_model(self, req: Request) -> dict:
        model = self._trained()
        out: dict = {"version": self.effect_version, "features": list(FEATURES),
                     "behaviors": model.behaviors}
        if req.payload["version"] == self.effect_version:
            out["unchanged"] = True
        else:
            out["model"] = model.to_dict()
        return out

    def _q_effect_predict(self, req: Request) -> dict:
        p = req.payload
        model = self._trained()
        delta, vis, _ = model.predict_outcome(p["f0"], p["behavior"], p["rho_f"])
        return {"delta": delta, "visibility": vis}

    # ---- state ----------------------------------------------------------------------------
    def state(self) -> dict:
        learners = {}
        for lname, ln in self.learners.items():
            d = ln.detector
            learners[lname] = {
                "detector": d.kind, **_detector_params(d), "tau": d.tau,
                "tau_rule": d.tau_rule, "smooth_m": d.smooth_m,
                "n_experiences": d.n_experiences, "n_handle_voxels": d.n_handle_voxels,
                "n_body_voxels": d.n_body_voxels, "metrics": d.metrics,
                "kinds": ln.info.get("kinds"), "trained_at": ln.info.get("trained_at"),
                "key_rule": ln.info.get("key_rule"),
                "lookup": [{"experience_id": e.experience_id, "object": e.object,
                            "orientation_deg": e.orientation_deg, "key": e.key,
                            "key_source": e.key_source, "n_steps": int(len(e.trajectory))}
                           for e in ln.lookup.entries],
            }
        cfg = self.config
        effects = dict(self.effects.counts(), version=self.effect_version,
                       metrics=self.effect_info.get("metrics", {}),
                       behaviors=self.effect_model.behaviors if self.effect_model else [])
        return {"experiences": self.store.counts(), "learners": learners, "effects": effects,
                "db": str(self.store.path),
                "defaults": {"detector": cfg.detector, "delta_m": cfg.delta_m,
                             "bins": cfg.bins, "tau_rule": cfg.tau_rule,
                             "smooth_m": cfg.smooth_m, "touch_radius_m": cfg.touch_radius_m,
                             "voxel_m": cfg.voxel_m}}

    def teardown(self) -> None:
        self.store.close()
        self.effects.close()
