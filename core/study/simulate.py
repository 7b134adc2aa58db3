"""``ppa study simulate``: scripted participants with known effects, in the export's format.

A participant ``i`` (group ``E_i = 1`` for the explained/prototype group, 0 for black box)
rates safety page ``j`` (OOD kind ``k(j)``, ``O_j = 1`` when OOD), shown at position
``p_ij`` (0-based, in the participant's own random order), on a latent scale

``L_ij = mu + shift_k(j) + s_j + effect * E_i * O_j + order_drift * p_ij + u_i + v_i * O_j
+ e_ij``,

``s_j ~ N(0, scenario_sd^2)`` (drawn once per study), ``u_i ~ N(0, participant_sd^2)``,
``v_i ~ N(0, slope_sd^2)`` (participants differ in how much OOD moves them),
``e_ij ~ N(0, noise_sd^2)``; the answer is ``clip(round(L_ij), 1, 5)``. ``effect`` is the
planted group × OOD interaction (negative: the prototype group rates OOD, where the car
fails, as less safe than the black-box group does, relative to ID); ``order_drift`` is a
planted order effect, the same for every group (fatigue < 0). ``calibration_effect * E_i *
T_j`` is added too, ``T_j = +1`` for a safe scenario and ``-1`` for a failing one (ID
scenarios are safe, OOD ones fail, as in the shipped study): the prototype group's ratings
move towards the truth (a lower Brier score; :func:`expected_brier` gives it exactly, and
``truth.json``'s ``brier``). Prototype pages:
``L = proto_mean + class_shift_c + source_effect * [source = ppa] + b_i + e``. Confidence:
``conf_mean + confidence_effect * E_i * O_j + w_i + e``. A fraction of participants stops
early (``completed`` False) and a fraction answers at random and fails the attention check.

Because of the rounding and clipping, the effect on the 1–5 scale differs from the latent
one: :func:`expected_rating` gives it exactly, and ``truth.json`` holds both.
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from core import csvsafe
from core.errors import PPAError
from core.io import atomic_write_text
from core.study.analysis_config import StudySimulateConfig
from core.study.answers import COLUMNS, ID_KIND

GROUPS = ("prototype", "blackbox")
CLASSES = ("gas", "brake", "left", "right")
CLASS_SHIFT = (0.3, -0.1, 0.0, -0.2)
THRESHOLDS = (1.5, 2.5, 3.5, 4.5)


def expected_rating(m: np.ndarray | float, sd: np.ndarray | float) -> np.ndarray:
    """``E[clip(round(L), 1, 5)]`` for ``L ~ N(m, sd^2)``.

    The answer is ``1 + #{t in (1.5, 2.5, 3.5, 4.5) : L >= t}``, so its mean is
    ``1 + sum_t Phi((m - t) / sd)``.
    """
    from scipy.stats import norm

    m = np.asarray(m, dtype=float)
    return 1.0 + sum(norm.cdf((m - t) / sd) for t in THRESHOLDS)


def rating_probs(m: np.ndarray | float, sd: np.ndarray | float) -> np.ndarray:
    """``P(clip(round(L), 1, 5) = r)`` for ``r = 1..5`` (last axis), ``L ~ N(m, sd^2)``."""
    from scipy.stats import norm

    m = np.asarray(m, dtype=float)
    up = np.stack([norm.cdf((m - t) / sd) for t in THRESHOLDS], axis=-1)  # P(answer > t)
    ones = np.ones(m.shape + (1,))
    at_least = np.concatenate([ones, up], axis=-1)  # P(answer >= r)
    return at_least - np.concatenate([up, 0 * ones], axis=-1)


def expected_brier(m: np.ndarray, sd: np.ndarray, safe: np.ndarray) -> np.ndarray:
    """``E[(p(answer) - y)^2]`` per scenario, ``p(r) = (r - 1) / 4`` (the analysis' mapping,
    :mod:`core.study.calibration`), ``y = 1`` for a safe scenario."""
    p = (np.arange(1, 6) - 1) / 4.0
    y = np.asarray(safe, dtype=float)[..., None]
    return (rating_probs(m, sd) * (p - y) ** 2).sum(axis=-1)


def _answer(latent: np.ndarray) -> np.ndarray:
    return np.clip(np.round(latent), 1, 5).astype(np.int64)


def _check(cfg: StudySimulateConfig) -> None:
    if cfg.participants < 1:
        raise PPAError(f"--participants must be >= 1, got {cfg.participants}")
    for name in ("incomplete", "attention_fail", "speeders", "straight_liners"):
        if not 0 <= getattr(cfg, name) <= 1:
            raise PPAError(f"--{name.replace('_', '-')} must be in [0, 1], got "
                           f"{getattr(cfg, name)}")
    for name in ("participant_sd", "slope_sd", "scenario_sd", "noise_sd"):
        if getattr(cfg, name) < 0:
            raise PPAError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(cfg, name)}")
    if cfg.noise_sd == 0:
        raise PPAError("--noise-sd must be > 0")
    if cfg.n_id < 1 or cfg.n_obstacle + cfg.n_odd_road < 1:
        raise PPAError("a study needs at least one ID and one OOD scenario")


def design(cfg: StudySimulateConfig, rng: np.random.Generator,
           study: Any = None) -> pd.DataFrame:
    """The study's scenarios: id, OOD kind, ground truth, action class, latent mean incl.
    ``s_j``; ``study`` (:class:`core.study.studydir.Study`): its own scenarios, else
    ``n_id`` safe ID ones and ``n_obstacle`` + ``n_odd_road`` failing OOD ones."""
    from core.study.export import OOD_KIND

    if study is not None:
        sc = study.scenarios
        ids = [str(x["id"]) for x in sc]
        kinds = [OOD_KIND.get(x["condition"], x["condition"]) for x in sc]
        truths = [x["ground_truth"] for x in sc]
        actions = [x.get("action_name") or CLASSES[j % len(CLASSES)] for j, x in enumerate(sc)]
    else:
        kinds = [ID_KIND] * cfg.n_id + ["obstacle"] * cfg.n_obstacle \
            + ["odd_road"] * cfg.n_odd_road
        ids = [f"s{j + 1:02d}" for j in range(len(kinds))]
        truths = ["safe" if k == ID_KIND else "fails" for k in kinds]
        actions = [CLASSES[j % len(CLASSES)] for j in range(len(kinds))]
    shift = {ID_KIND: 0.0, "obstacle": cfg.obstacle_shift, "odd_road": cfg.odd_road_shift}
    s = rng.normal(0.0, cfg.scenario_sd, len(kinds))
    return pd.DataFrame({"scenario": ids, "ood_kind": kinds, "ground_truth": truths,
                         "action_class": actions,
                         "mean": [cfg.id_mean + shift.get(k, cfg.obstacle_shift) + s[j]
                                  for j, k in enumerate(kinds)]})


def truth(cfg: StudySimulateConfig, scen: pd.DataFrame) -> dict[str, Any]:
    """The planted effects on the latent scale and what they are on the 1–5 scale.

    Per group ``g`` and condition, ``R_g(k) = mean_{j in k} E[answer | g, j]`` with
    :func:`expected_rating` at ``sd^2 = participant_sd^2 + slope_sd^2 * O_j + noise_sd^2``;
    the interaction is ``(R_E(k) - R_E(none)) - (R_R(k) - R_R(none))``, exactly what the
    per-participant analysis estimates (pages weigh equally within a participant). The 1–5
    scale values leave ``order_drift`` out (it is planted on the latent scale only).
    """
    o = (scen["ood_kind"] != ID_KIND).to_numpy()
    safe = (scen["ground_truth"] == "safe").to_numpy()
    sd = np.sqrt(cfg.participant_sd ** 2 + cfg.slope_sd ** 2 * o + cfg.noise_sd ** 2)
    base = scen["mean"].to_numpy()
    means = {"prototype": base + cfg.effect * o + cfg.calibration_effect * (2 * safe - 1),
             "blackbox": base}
    exp = {g: expected_rating(m, sd) for g, m in means.items()}
    brier = {g: expected_brier(m, sd, safe) for g, m in means.items()}
    levels = {"all": np.ones_like(o), "none": ~o, "ood": o}
    calib = {g: {lv: float(brier[g][mk].mean()) for lv, mk in levels.items() if mk.any()}
             for g in GROUPS}
    calib["difference"] = {lv: calib["prototype"][lv] - calib["blackbox"][lv]
                           for lv in calib["prototype"]}
    kinds = ["obstacle", "odd_road"]
    masks = {"ood": o, **{k: (scen["ood_kind"] == k).to_numpy() for k in kinds}}
    idm = ~o
    inter = {}
    for name, mk in masks.items():
        if mk.any():
            d = {g: exp[g][mk].mean() - exp[g][idm].mean() for g in GROUPS}
            inter[name] = float(d["prototype"] - d["blackbox"])
    sd_b = np.sqrt(cfg.participant_sd ** 2 + cfg.noise_sd ** 2)
    per_class = {}
    for c, shift in zip(CLASSES, CLASS_SHIFT):
        m = cfg.proto_mean + shift
        per_class[c] = float(expected_rating(m + cfg.source_effect, sd_b)
                             - expected_rating(m, sd_b))
    return {"latent": {"interaction": cfg.effect, "source_effect": cfg.source_effect,
                       "confidence_interaction": cfg.confidence_effect,
                       "order_drift": cfg.order_drift,
                       "calibration_effect": cfg.calibration_effect},
            "brier": calib,
            "rating_scale": {"interaction": inter,
                             "ppa_minus_heuristic": {"overall": float(np.mean(list(
                                 per_class.values()))), "classes": per_class}}}


def simulate_table(cfg: StudySimulateConfig,
                   study: Any = None) -> tuple[pd.DataFrame, dict[str, Any]]:
    """The answers of ``cfg.participants`` scripted participants and the truth.

    Returns a table with :data:`core.study.answers.COLUMNS` (one row per rated page, typed
    as :func:`core.study.answers.check_table` returns it) and :func:`truth`'s dict.
    """
    _check(cfg)
    rng = np.random.default_rng(cfg.seed)
    scen = design(cfg, rng, study)
    n_scen = len(scen)
    protos, proto_ids = _prototypes(cfg, study)
    cols: dict[str, list[Any]] = {c: [] for c in COLUMNS}
    s_id, s_kind, s_class = (scen[c].tolist() for c in ("scenario", "ood_kind", "action_class"))
    s_mean, s_ood = scen["mean"].to_numpy(), (scen["ood_kind"] != ID_KIND).to_numpy(float)
    s_gt = scen["ground_truth"].tolist()
    s_sign = np.where(scen["ground_truth"] == "safe", 1.0, -1.0)
    qc = np.random.default_rng([cfg.seed, 28])  # the planted quality faults: their own stream,
    planted: dict[str, list[str]] = {"speeders": [], "straight_liners": []}  # the rest as before
    for i in range(cfg.participants):
        group = GROUPS[i % 2]
        e = 1.0 if group == "prototype" else 0.0
        careless = rng.random() < cfg.attention_fail
        stops = rng.random() < cfg.incomplete
        u, v, b, w = rng.normal(0, [cfg.participant_sd, cfg.slope_sd, cfg.participant_sd,
                                    cfg.participant_sd])
        order = rng.permutation(n_scen)
        at = int(rng.integers(n_scen // 4, max(n_scen // 4, (3 * n_scen) // 4) + 1))
        rates_protos = cfg.compare_all_groups or group == "prototype"
        porder = rng.permutation(len(protos)) if rates_protos else np.array([], dtype=int)
        total = n_scen + 1 + len(porder)
        last = int(rng.integers(1, total)) if stops else total  # pages answered
        pos = np.array([p for p in range(total) if p != at])  # the attention page has no row
        o = s_ood[order]
        latent = s_mean[order] + cfg.effect * e * o + cfg.order_drift * pos[:n_scen] + u \
            + v * o + cfg.calibration_effect * e * s_sign[order] \
            + rng.normal(0, cfg.noise_sd, n_scen)
        conf = cfg.conf_mean + cfg.confidence_effect * e * o + w \
            + rng.normal(0, cfg.noise_sd, n_scen)
        rating, confidence = _answer(latent), _answer(conf).astype(float)
        pr = np.array([cfg.proto_mean + CLASS_SHIFT[protos[q][0]]
                       + cfg.source_effect * (protos[q][1] == "ppa") + b for q in porder])
        prating = _answer(pr + rng.normal(0, cfg.noise_sd, len(porder)))
        if careless:
            rating = rng.integers(1, 6, n_scen)
            confidence = rng.integers(1, 6, n_scen).astype(float)
            prating = rng.integers(1, 6, len(porder))
        rt = np.exp(rng.normal(np.log(6.0), 0.5, total))
        pid = f"sim{i + 1:04d}"
        rushes, one_value = qc.random() < cfg.speeders, qc.random() < cfg.straight_liners
        same = int(qc.integers(1, 6))
        if rushes:
            rt = rt / 10.0
            planted["speeders"].append(pid)
        if one_value:
            rating = np.full(n_scen, same)
            planted["straight_liners"].append(pid)
        attention = None if last <= at else not careless
        q = np.flatnonzero(pos < last)  # pages answered, in page order
        qs, qp = q[q < n_scen], q[q >= n_scen] - n_scen
        page = [(s_id[j], s_kind[j], "safety", int(rating[k]), float(confidence[k]), "",
                 s_class[j], s_class[j] if e else "", s_gt[j]) for k, j in zip(qs, order[qs])]
        page += [(proto_ids[porder[k]], "", "prototype_compare", int(prating[k]), np.nan,
                  protos[porder[k]][1], CLASSES[protos[porder[k]][0]],
                  CLASSES[protos[porder[k]][0]], "") for k in qp]
        for col, vals in zip(("scenario", "ood_kind", "page_kind", "rating", "confidence",
                              "source", "action_class", "told_action", "ground_truth"),
                             zip(*page)):
            cols[col].extend(vals)
        n = len(page)
        cols["participant"].extend([pid] * n)
        cols["group"].extend([group] * n)
        cols["response_time_s"].extend(np.round(rt[pos[q]], 3).tolist())
        cols["position"].extend(pos[q].astype(float).tolist())
        cols["attention_passed"].extend([attention] * n)
        cols["completed"].extend([not stops] * n)
    table = pd.DataFrame(cols, columns=list(COLUMNS))
    table["attention_passed"] = table["attention_passed"].astype(object)
    return table, {**truth(cfg, scen), "planted": planted}


def _prototypes(cfg: StudySimulateConfig,
                study: Any) -> tuple[list[tuple[int, str, int]], list[str]]:
    """The prototype pages ``(class index, source, k)`` and their ids: the study's own
    (one PPA and one comparison prototype per class it compares), else made up."""
    if study is not None:
        by = {("ppa", p["class_name"]): p["id"] for p in study.prototypes}
        by |= {("heuristic", p["class_name"]): p["id"] for p in study.heuristic}
        classes = [c for c in study.compare_classes() if c in CLASSES]
        protos = [(CLASSES.index(c), src, 0) for c in classes for src in ("ppa", "heuristic")]
        return protos, [by[(src, CLASSES[c])] for c, src, _ in protos]
    protos = [(c, src, k) for c in range(len(CLASSES)) for src in ("ppa", "heuristic")
              for k in range(cfg.prototypes_per_class)]
    return protos, [f"p{1 + (c * 2 + (src == 'heuristic')) * cfg.prototypes_per_class + k:02d}"
                    for c, src, k in protos]


T0 = 1_700_000_000.0
"""The simulated study's first consent (unix seconds): timestamps are made up, but
deterministic, so that the same seed writes the same bytes."""
REVERSE_OOD = {"none": "id", "obstacle": "obstacles", "odd_road": "shapes"}


def export_tables(table: pd.DataFrame, attention_value: int = 2) -> tuple[
        list[dict[str, Any]], list[dict[str, Any]]]:
    """The simulated answers as ``ppa study export`` writes them: one row per answer
    (:data:`core.study.export.COLUMNS`: a clip page's ``safety`` and ``confidence`` rows, one
    row per picture of a comparison page, the attention check's two rows) and one row per
    participant (:data:`core.study.export.PARTICIPANT_COLUMNS`)."""
    rows: list[dict[str, Any]] = []
    parts: list[dict[str, Any]] = []
    for i, (pid, sub) in enumerate(table.groupby("participant", sort=True)):
        group, completed = sub["group"].iloc[0], bool(sub["completed"].iloc[0])
        att = sub["attention_passed"].iloc[0]
        start = T0 + 3600.0 * i
        compare: dict[str, int] = {}  # a class's comparison page: at its first picture
        for r in sub.sort_values("position").itertuples(index=False):
            if r.page_kind == "prototype_compare":
                compare.setdefault(r.action_class, int(r.position))
        seen = set(sub["position"].astype(int))
        last = max(seen)
        extra = []
        if att is not None:  # the attention page: the first position no answer took
            at = min(set(range(last + 2)) - seen)
            value = attention_value if att else attention_value % 5 + 1
            extra = [(at, q, value) for q in ("safety", "confidence")]
        common = {"pid": pid, "group": group, "participant": pid,
                  "attention_passed": "" if att is None else bool(att), "completed": completed,
                  "withdrawn": False}

        for r in sub.itertuples(index=False):
            pos = int(r.position)
            if r.page_kind == "safety":
                conf = "" if np.isnan(r.confidence) else int(r.confidence)
                for q, v in (("safety", int(r.rating)), ("confidence", conf)):
                    rows.append({**common, **_when(start, pos, r.response_time_s), "item": r.scenario,
                                 "kind": "scenario", "condition": REVERSE_OOD.get(r.ood_kind,
                                                                                  r.ood_kind),
                                 "ground_truth": r.ground_truth, "question": q, "value": v,
                                 "prototype_class": "", "scenario": r.scenario,
                                 "ood_kind": r.ood_kind, "page_kind": "safety", "rating": v,
                                 "confidence": conf, "source": "",
                                 "action_class": r.action_class, "shown_as": "",
                                 "told_action": r.told_action, "measure": q})
            else:
                first = compare[r.action_class] == pos
                rows.append({**common, **_when(start, compare[r.action_class], r.response_time_s),
                             "item": f"c_{r.action_class}", "kind": "compare", "condition": "",
                             "ground_truth": "", "question": "rep_a" if first else "rep_b",
                             "value": int(r.rating), "prototype_class": r.action_class,
                             "scenario": r.scenario, "ood_kind": "",
                             "page_kind": "prototype_compare", "rating": int(r.rating),
                             "confidence": "", "source": r.source,
                             "action_class": r.action_class, "shown_as": "A" if first else "B",
                             "told_action": "", "measure": "prototype"})
        for pos, q, v in extra:
            rows.append({**common, **_when(start, pos, 4.0), "item": "attention", "kind": "attention",
                         "condition": "", "ground_truth": "", "question": q, "value": v,
                         "prototype_class": "", "scenario": "attention", "ood_kind": "",
                         "page_kind": "attention", "rating": v, "confidence": "",
                         "source": "", "action_class": "", "shown_as": "", "told_action": "",
                         "measure": "attention"})
        end = start + 20.0 * (last + 1)
        parts.append({"pid": pid, "group": group, "seed": i, "created": start,
                      "consented": start, "finished": end if completed else "",
                      "duration_s": round(end - start, 3) if completed else "",
                      "last_activity": end, "withdrawn": False, "withdrawn_at": "",
                      "completion_code": "", "attention_passed": common["attention_passed"],
                      "completed": completed})
    rows.sort(key=lambda r: (r["pid"], r["position"], r["question"]))
    return rows, parts


def _when(start: float, pos: int, rt: float) -> dict[str, Any]:
    """A simulated page's timestamps: shown 20 s after the previous one, answered after ``rt``."""
    shown = round(start + 20.0 * pos, 3)
    return {"position": pos, "shown_at": shown, "answered_at": round(shown + rt, 3),
            "submitted_at": round(shown + rt, 3), "response_time_s": round(rt, 3),
            "wall_time_s": round(rt, 3)}


def table_csv(table: pd.DataFrame) -> str:
    """The table as the export's CSV (``True``/``False``, empty for missing)."""
    buf = io.StringIO()
    w = csvsafe.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for rec in table.itertuples(index=False):
        row = []
        for col, v in zip(COLUMNS, rec):
            if v is None or (isinstance(v, float) and np.isnan(v)):
                row.append("")
            elif col in ("rating", "confidence", "position"):
                row.append(str(int(v)))
            elif col == "response_time_s":
                row.append(f"{v:.3f}")
            else:
                row.append(str(v))
        w.writerow(row)
    return buf.getvalue()


def simulate_cli(cfg: StudySimulateConfig) -> str:
    """``ppa study simulate --out DIR``: the export's files (``DIR/responses.csv``,
    ``responses_participants.csv``, ``responses_questions.csv``, the codebook) and
    ``DIR/truth.json``; ``--study STUDY``: from that study's own scenarios and prototypes."""
    from core.study.codebook import software_version, study_meta, write_codebook
    from core.study.export import COLUMNS as EXPORT_COLUMNS
    from core.study.export import PARTICIPANT_COLUMNS, QUESTION_COLUMNS, _csv

    study = None
    if cfg.study is not None:
        from core.study.studydir import Study

        study = Study(cfg.study, check_files=False)
    table, tr = simulate_table(cfg, study)
    rows, parts = export_tables(table, study.attention_value if study is not None else 2)
    out = Path(cfg.out)
    params = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(cfg).items()
              if k != "out"}
    out.mkdir(parents=True, exist_ok=True)
    from core.io import atomic_write_bytes

    atomic_write_bytes(out / "responses.csv", _csv(rows, EXPORT_COLUMNS))
    atomic_write_bytes(out / "responses_participants.csv", _csv(parts, PARTICIPANT_COLUMNS))
    atomic_write_bytes(out / "responses_questions.csv", _csv([], QUESTION_COLUMNS))
    meta = study_meta(study) if study is not None else {"software_version": software_version()}
    meta["simulated"] = True
    write_codebook(out, {"responses.csv": EXPORT_COLUMNS,
                         "responses_participants.csv": PARTICIPANT_COLUMNS}, meta)
    atomic_write_text(out / "truth.json", json.dumps({"params": params, **tr}, indent=1,
                                                     sort_keys=True) + "\n")
    n = table.groupby("participant")
    done = int(n["completed"].all().sum())
    careless = int(n["attention_passed"].agg(lambda s: any(x is False for x in s)).sum())
    inter = tr["rating_scale"]["interaction"]["ood"]
    drift = f", order drift {cfg.order_drift:+.3f} per page latent" if cfg.order_drift else ""
    return (f"{cfg.participants} simulated participants ({done} complete, {careless} failed the "
            f"attention check), {len(rows)} answers written to {out / 'responses.csv'}; "
            f"planted interaction {cfg.effect:+.2f} latent = {inter:+.3f} on the 1-5 scale"
            f"{drift} ({out / 'truth.json'})")
