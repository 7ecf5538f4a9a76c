"""Causal action influence from 64x64 pixels: CAI on learned slots against CAI on the true state.

The thesis (5.5.2) says CAI (https://arxiv.org/abs/2106.03443) is compatible with learned object
representations that meet its assumptions; this measures it. On ``MultiObjectRearrange`` (push,
1 and 2 pucks, 2-d xy actions, ``control_labels=True``: counterfactual per-puck control labels),
rendered as the committed slot encoder (``benchmarks/results/slots/slots.pt``) was trained on
(its ``camera_zoom`` and ``robot_rgba``):

1. collect episodes, half with uniform random actions and half with a noisy scripted policy
   (segments of: push a puck, move to a random point, random actions); split them by episode
   into train / validation (from train) / held-out;
2. ``slots``: encode every frame (:class:`~torchrl_oc.transforms.SlotEncoderTransform`, object
   slots only: ``SLOT_PRESENCE["objects"]``), turn the slots into entities matched through time
   (:class:`~torchrl_oc.transforms.SlotEntities`: ``where``, spreads and ``what``; unseen
   entities held ``--max-age`` steps), train a
   :class:`~torchrl_oc.modules.SlotTransitionModel` with
   :class:`~torchrl_oc.objectives.SlotTransitionLoss` (change of each entity's ``where`` x, y);
3. ``state``: the same model and training on the ground-truth entities (gripper and puck xy,
   normalised, with the same colours as features);
4. score each held-out state with :class:`~torchrl_oc.cai.scorer.CAIScorer` (one call for all
   entities, ``entity_models()``, K = ``--num-samples``); puck k's ``C(s_t)`` from pixels is the
   score of the entity whose ``what`` is its colour (within ``alpha``); a puck without such an
   entity (fully hidden, not held) scores 0. AUC / AP / best F1 over all (step, puck) pairs
   against ``("next", "control")``.

Per puck count the JSON also splits the pairs by what the pixels show of the puck
(``coverage``): ``slots_where_puck_seen`` / ``state_where_puck_seen`` (the puck has a slot in
this frame), ``slots_where_puck_held`` (hidden, its entity held as last seen), and
``occlusion_as_score`` (not CAI: "the puck is not seen" as a detector). Seen from the top, the
gripper covers the puck it pushes, so most controlled steps are steps where the puck is hidden
(``coverage.controlled_pairs_puck_seen``).

Also: the entities' re-identification rate (:attr:`SlotEntities.reid_rate`) on the held-out
episodes for the committed encoder and for a broken one (the same architecture untrained, with
random initial slots per frame) -- the basis of ``SlotEntities(min_reid_rate=)`` -- and the time
per frame, one frame at a time on one thread, of encoding + entity tracking + scoring every
entity.

Writes ``benchmarks/results/influence_detection_slots.json`` and ``.png`` (one held-out
episode: frames, each puck's C(s_t) from pixels and from the state, true control shaded)::

    python benchmarks/influence_detection_slots.py
    python benchmarks/influence_detection_slots.py --n-objects 2 --episodes 40 --epochs 5  # quick
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import torchrl_oc  # noqa: F401  (first: sets MUJOCO_GL, imports torchrl before mujoco)

# isort: split

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from tqdm.auto import tqdm  # noqa: E402

from torchrl_oc.cai.datasets import split_episodes  # noqa: E402
from torchrl_oc.cai.scorer import CAIScorer  # noqa: E402
from torchrl_oc.cai.training import fit_transition_model  # noqa: E402
from torchrl_oc.envs import make_env  # noqa: E402
from torchrl_oc.envs._rearrange_scene import HAND_RANGE, PUCK_COLORS, TABLE_CENTER  # noqa: E402
from torchrl_oc.envs.multi_object_rearrange import observation_slices  # noqa: E402
from torchrl_oc.metrics.detection import detection_metrics  # noqa: E402
from torchrl_oc.modules import SlotTransitionModel, load_slot_model  # noqa: E402
from torchrl_oc.modules.slot_checkpoint import SLOT_MODELS  # noqa: E402
from torchrl_oc.objectives import SlotTransitionLoss  # noqa: E402
from torchrl_oc.smorl import SLOT_PRESENCE  # noqa: E402
from torchrl_oc.transforms import SlotEncoderTransform, SlotEntities  # noqa: E402
from torchrl_oc.transforms.slot_entities import entity_observation  # noqa: E402
from torchrl_oc.utils.host import host_info  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "influence_detection_slots.json"
ENCODER = ROOT / "benchmarks" / "results" / "slots" / "slots.pt"
#: the rendered puck colours: the scene's lights brighten them about 1.5x (PUCK_COLORS' note)
RENDERED_PUCK = np.clip(1.5 * PUCK_COLORS[:, :3], 0, 1)
#: ground-truth entity normalisation: xy -> (xy - centre) / SCALE_M
SCALE_M = 0.3


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--encoder", type=Path, default=ENCODER)
    p.add_argument("--n-objects", type=int, nargs="+", default=[1, 2])
    p.add_argument("--episodes", type=int, default=300, help="per puck count, half scripted")
    p.add_argument("--steps", type=int, default=40, help="steps per episode")
    p.add_argument("--held-out", type=float, default=0.2)
    p.add_argument("--val-fraction", type=float, default=0.1, help="of the training episodes")
    p.add_argument("--epochs", type=int, default=60)
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--num-cells", type=int, default=128)
    p.add_argument("--depth", type=int, default=2)
    p.add_argument("--min-var", type=float, default=1e-4)
    p.add_argument("--target-scale", type=float, default=10.0)
    p.add_argument("--num-samples", type=int, default=64, help="K, CAI candidate actions")
    p.add_argument("--alpha", type=float, default=0.3, help="what match threshold")
    p.add_argument("--max-age", type=int, default=40, help="SlotEntities: steps to hold")
    p.add_argument(
        "--occluded", choices=["hold", "follow"], default="hold",
        help="SlotEntities: a hidden puck stays as last seen (hold) or moves with its occluder",
    )  # fmt: skip
    p.add_argument("--follow-radius", type=float, default=0.3, help="SlotEntities, with follow")
    p.add_argument(
        "--anchor", choices=["entity", "hand"], default="entity",
        help="with --occluded follow: a hidden puck moves with the nearest re-identified entity "
        "(entity), or with the gripper's image position from the robot's own sensing (hand: "
        "MultiObjectRearrangeEnv.image_coordinates of the grip site)",
    )  # fmt: skip
    p.add_argument(
        "--targets", choices=["seen", "present"], default="seen",
        help="slot model targets: entities seen at t+1, or also held ones (with --occluded "
        "follow: the occluder's motion)",
    )  # fmt: skip
    p.add_argument("--extra-entities", type=int, default=2, help="entity positions beyond n+1")
    p.add_argument("--timing-frames", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--data-cache", type=Path, default=None, help="folder to keep episodes in")
    p.add_argument(
        "--collect-only", action="store_true", help="fill --data-cache with episodes and exit"
    )
    p.add_argument("--out", type=Path, default=OUT)
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    if args.anchor == "hand" and args.occluded != "follow":
        p.error("--anchor hand is the point hidden pucks follow: add --occluded follow")
    return args


class ScriptedPush:
    """Segments of 6-15 steps: push a random puck (toward it and on through it), go to a random
    point of the gripper's box, or uniform random actions; Gaussian noise (std 0.3) on top."""

    def __init__(self, n: int, generator: torch.Generator, noise: float = 0.3) -> None:
        self.n, self.g, self.noise = n, generator, noise
        self.left, self.mode, self.arg = 0, 0, None
        self.sl = observation_slices(n)

    def _new_segment(self) -> None:
        g = self.g
        self.left = int(torch.randint(6, 16, (1,), generator=g))
        self.mode = int(torch.multinomial(torch.tensor([0.6, 0.2, 0.2]), 1, generator=g))
        if self.mode == 0:
            self.arg = int(torch.randint(self.n, (1,), generator=g))
        elif self.mode == 1:
            u = torch.rand(2, generator=g) * 2 - 1
            self.arg = torch.as_tensor(TABLE_CENTER + u.numpy() * HAND_RANGE, dtype=torch.float32)

    def __call__(self, td):
        if self.left <= 0:
            self._new_segment()
        self.left -= 1
        obs = td["observation"]
        grip = obs[self.sl["gripper_pos"]][:2]
        if self.mode == 0:
            puck = obs[self.sl[f"object{self.arg}_pos"]][:2]
            d = puck - grip
            action = d / d.norm().clamp_min(1e-6)
        elif self.mode == 1:
            action = ((self.arg - grip) / 0.05).clamp(-1, 1)
        else:
            action = torch.rand(2, generator=self.g) * 2 - 1
        action = action + self.noise * torch.randn(2, generator=self.g)
        td["action"] = action.clamp(-1, 1)
        return td


def collect(n: int, args, env_kwargs: dict) -> TensorDict:
    env = make_env(
        "MultiObjectRearrange",
        n_objects=n,
        mode="push",
        action_mode="xy",
        from_pixels=True,
        goal_pixels=False,
        control_labels=True,
        max_episode_steps=args.steps,
        **env_kwargs,
    )
    env.set_seed(args.seed + n)
    g = torch.Generator().manual_seed(args.seed + 100 * n)
    episodes = []
    with torch.no_grad(), torch.random.fork_rng(devices=[]):
        torch.manual_seed(args.seed + n)
        for e in tqdm(range(args.episodes), desc=f"collect {n}", disable=args.no_progress):
            scripted = e % 2 == 1
            policy = ScriptedPush(n, g) if scripted else None
            td = env.rollout(args.steps, policy, break_when_any_done=True)
            td["scripted"] = torch.full((td.shape[0], 1), scripted)
            episodes.append(td)
    env.close()
    return torch.stack(episodes, 0)


def encode(encoder: SlotEncoderTransform, data: TensorDict, chunk: int = 256) -> None:
    """Write ``"slots"`` and ``("next", "slots")`` for episodes ``[E, T]`` (per-frame model)."""
    e, t = data.shape
    frames = torch.cat((data["pixels"], data["next", "pixels"][:, -1:]), 1).reshape(-1, 64, 64, 3)
    parts = [encoder.encode(frames[i : i + chunk]) for i in range(0, frames.shape[0], chunk)]
    slots = torch.cat(parts, 0).exclude("mask")
    slots = slots.reshape(e, t + 1, slots.shape[-1])
    data["slots"] = slots[:, :-1]
    data["next", "slots"] = slots[:, 1:]


def gt_entities(data: TensorDict, n: int, prefix=()) -> None:
    """Ground-truth entities (gripper, then pucks): normalised xy and the rendered colour."""
    obs = data[(*prefix, "observation")]
    sl = observation_slices(n)
    centre = torch.as_tensor(TABLE_CENTER, dtype=torch.float32)
    xy = [obs[..., sl["gripper_pos"]][..., :2]] + [
        obs[..., sl[f"object{k}_pos"]][..., :2] for k in range(n)
    ]
    xy = (torch.stack(xy, -2) - centre) / SCALE_M
    colours = torch.as_tensor(
        np.concatenate([[[0.08] * 3], RENDERED_PUCK[:n]]), dtype=torch.float32
    )
    state = torch.cat((xy, colours.expand(*xy.shape[:-1], 3)), -1)
    ones = torch.ones(state.shape[:-1], dtype=torch.bool)
    age = torch.zeros(state.shape[:-1], dtype=torch.long)
    ent = TensorDict({"state": state, "present": ones, "seen": ones, "age": age}, state.shape[:-1])
    data[(*prefix, "gt_entities")] = ent
    data[(*prefix, "gt_observation")] = entity_observation(state, ones, age, 0)


def train_and_score(
    data_train,
    data_val,
    data_test,
    *,
    num_entities,
    entity_dim,
    obs_key,
    ent_key,
    action_spec,
    args,
    desc,
):
    torch.manual_seed(args.seed)  # the model's initial weights
    model = SlotTransitionModel(
        num_entities, entity_dim, 2, 2, num_cells=args.num_cells, depth=args.depth,
        min_var=args.min_var, observation_key=obs_key,
    )  # fmt: skip
    loss = SlotTransitionLoss(model, target_scale=args.target_scale)
    loss.set_keys(
        state=(ent_key, "state"),
        next_state=("next", ent_key, "state"),
        present=(ent_key, "present"),
        next_seen=("next", ent_key, args.targets if ent_key == "entities" else "seen"),
    )
    t0 = time.perf_counter()
    history = fit_transition_model(
        loss, data_train, epochs=args.epochs, batch_size=args.batch_size, lr=args.lr,
        validation_data=data_val, restore_best=True, seed=args.seed,
        progress=not args.no_progress, desc=desc,
    )  # fmt: skip
    train_s = time.perf_counter() - t0
    with torch.no_grad():
        test_nll = float(loss(data_test.reshape(-1))["loss_transition"])
    scorer = CAIScorer(
        model.entity_models(), action_spec, num_samples=args.num_samples,
        observation_key=obs_key, group_key=f"cai_{ent_key}", seed=args.seed,
    )  # fmt: skip
    t0 = time.perf_counter()
    scores = scorer.score(data_test[obs_key])
    score_s = time.perf_counter() - t0
    scores = torch.cat([scores[(f"cai_{ent_key}", f"entity{j}")] for j in range(num_entities)], -1)
    info = {
        "train_s": round(train_s, 1),
        "score_s": round(score_s, 1),
        "best_epoch": history.get("best_epoch"),
        "best_validation_nll": history.get("best_validation_nll"),
        "final_train_nll": history.get("final_train_nll"),
        "held_out_nll": test_nll,
    }
    return model, scorer, scores, info


def puck_entity(entities: TensorDict, n: int, alpha: float) -> torch.Tensor:
    """``[*B, n]`` the entity index of each puck (what nearest its colour, within alpha), -1."""
    colours = torch.as_tensor(RENDERED_PUCK[:n], dtype=torch.float32)
    dist = (entities["what"].unsqueeze(-2) - colours).norm(dim=-1)  # [*B, N, n]
    dist = dist.masked_fill(~entities["present"].unsqueeze(-1), float("inf"))
    best, idx = dist.min(-2)
    return torch.where(best < alpha, idx, -1)


def _share(mask: torch.Tensor) -> float | None:
    return round(float(mask.float().mean()), 4) if mask.numel() else None


def metrics(scores: torch.Tensor, labels: torch.Tensor, mask: torch.Tensor | None = None) -> dict:
    if mask is not None:
        scores, labels = scores[mask], labels[mask]
    if labels.all() or not labels.any():
        return {"n": int(labels.numel()), "note": "one class only"}
    out = detection_metrics(scores.double().reshape(-1), labels.reshape(-1))
    return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in out.items()}


def time_per_frame(
    encoder,
    entities: SlotEntities,
    scorer: CAIScorer,
    pixels: torch.Tensor,
    anchors: torch.Tensor | None = None,
) -> dict:
    """Encode + track + score, one frame at a time (as an agent acting would); ``anchors``
    ``[T, 2]``: the anchor point of each frame, for ``SlotEntities(anchor_key=...)``."""
    enc_t, track_t, score_t = [], [], []
    prev = None
    with torch.no_grad():
        for i in range(pixels.shape[0] + 10):
            frame = pixels[i % pixels.shape[0]]
            t0 = time.perf_counter()
            slots = encoder.encode(frame)
            t1 = time.perf_counter()
            points = ()
            if anchors is not None and prev is not None:
                j = i % pixels.shape[0]
                points = (anchors[j - 1], anchors[j])
            ent = entities.track(prev, slots, *points)
            obs = entity_observation(ent["state"], ent["present"], ent["age"], entities.max_age)
            t2 = time.perf_counter()
            scorer.score(obs)
            t3 = time.perf_counter()
            prev = ent
            if i >= 10:  # warm-up
                enc_t.append(t1 - t0), track_t.append(t2 - t1), score_t.append(t3 - t2)
    ms = lambda v: round(1000 * float(np.mean(v)), 2)  # noqa: E731
    return {
        "frames": len(enc_t),
        "encode_ms": ms(enc_t),
        "track_ms": ms(track_t),
        "score_ms": ms(score_t),
        "total_ms": ms(np.add(np.add(enc_t, track_t), score_t)),
    }


def run(n: int, args, encoder, env_kwargs) -> tuple[dict, dict]:
    t_start = time.perf_counter()
    cache = None
    if args.data_cache is not None:
        cache = (
            args.data_cache / f"rearrange_push_n{n}_e{args.episodes}_t{args.steps}_s{args.seed}.pt"
        )
    if cache is not None and cache.exists():
        data = torch.load(cache, weights_only=False)
    else:
        data = collect(n, args, env_kwargs)
        if cache is not None:
            cache.parent.mkdir(parents=True, exist_ok=True)
            torch.save(data, cache)
    collect_s = time.perf_counter() - t_start
    if args.collect_only:
        return {"collect_s": round(collect_s, 1)}, {}
    data.names = None  # rollouts are named [..., "time"]; entities add a dim
    train, test = split_episodes(data, held_out_fraction=args.held_out, seed=args.seed)
    train, val = split_episodes(train, held_out_fraction=args.val_fraction, seed=args.seed + 1)
    scripted = int(data["scripted"][:, 0].sum())
    del data
    test_pixels = test["pixels"]
    t0 = time.perf_counter()
    encoded = None
    if cache is not None:  # the slots of the same split, encoded by the same encoder
        encoded = cache.with_name(f"{cache.stem}_slots_{args.encoder.stem}_h{args.held_out}.pt")
    if encoded is not None and encoded.exists():
        slots = torch.load(encoded, weights_only=False)
        for part, part_slots in zip((train, val, test), slots, strict=True):
            part.update(part_slots)
    else:
        for part in (train, val, test):
            encode(encoder, part)
        if encoded is not None:
            keys = ("slots", ("next", "slots"))
            torch.save([part.select(*keys) for part in (train, val, test)], encoded)
    encode_s = time.perf_counter() - t0
    n_ent = n + 1 + args.extra_entities
    anchor_key = None
    if args.anchor == "hand":
        anchor_key = "hand_where"
        camera = make_env("MultiObjectRearrange", n_objects=n, mode="push", **env_kwargs)
        for part in (train, val, test):
            for prefix in ((), ("next",)):
                grip = part[(*prefix, "observation")][..., :3]
                part[(*prefix, anchor_key)] = camera.image_coordinates(grip)
        camera.close()
    entities = SlotEntities(
        num_entities=n_ent, alpha=args.alpha, max_age=args.max_age, where_dims=4,
        include_what=True, min_reid_rate=0.0, occluded=args.occluded,
        follow_radius=args.follow_radius, anchor_key=anchor_key,
    )  # fmt: skip
    for part in (train, val):
        entities(part)
    entities.reset_reid_stats()
    entities(test)
    reid = entities.reid_rate
    for part in (train, val, test):
        for key in ("pixels", ("next", "pixels"), "slots", ("next", "slots")):
            part.pop(key, None)
        gt_entities(part, n)
        gt_entities(part, n, prefix=("next",))
    env = make_env("MultiObjectRearrange", n_objects=n, mode="push", action_mode="xy")
    action_spec = env.action_spec
    env.close()
    entity_dim = test["entity_observation"].shape[-1] // n_ent
    labels = test["next", "control"]  # [E, T, n]
    res = {}
    s_model, s_scorer, s_scores, s_info = train_and_score(
        train, val, test, num_entities=n_ent, entity_dim=entity_dim, obs_key="entity_observation",
        ent_key="entities", action_spec=action_spec, args=args, desc=f"slots {n}",
    )  # fmt: skip
    g_model, _, g_scores, g_info = train_and_score(
        train, val, test, num_entities=n + 1, entity_dim=test["gt_observation"].shape[-1] // (n + 1),
        obs_key="gt_observation", ent_key="gt_entities", action_spec=action_spec, args=args,
        desc=f"state {n}",
    )  # fmt: skip
    which = puck_entity(test["entities"], n, args.alpha)  # [E, T, n]
    slot_puck = torch.where(which >= 0, s_scores.gather(-1, which.clamp_min(0)), 0.0)
    state_puck = g_scores[..., 1:]
    found = which >= 0
    age = test["entities", "age"].gather(-1, which.clamp_min(0))
    seen = found & (age == 0)
    res["state"] = metrics(state_puck, labels)
    res["slots"] = metrics(slot_puck, labels)
    res["slots_where_puck_seen"] = metrics(slot_puck, labels, seen)
    res["state_where_puck_seen"] = metrics(state_puck, labels, seen)
    res["slots_where_puck_held"] = metrics(slot_puck, labels, found & ~seen)
    # not CAI: "the puck is not seen in this frame" as a score (the arm hides the puck it pushes)
    res["occlusion_as_score"] = metrics((~seen).float(), labels)
    res["coverage"] = {
        "pairs": int(labels.numel()),
        "control_rate": round(float(labels.float().mean()), 4),
        "puck_entity_seen": round(float(seen.float().mean()), 4),
        "puck_entity_held": round(float((found & ~seen).float().mean()), 4),
        "puck_no_entity": round(float((~found).float().mean()), 4),
        "controlled_pairs_puck_seen": _share(seen[labels]),
        "controlled_pairs_puck_held": _share((found & ~seen)[labels]),
    }
    res["reid_rate_held_out"] = None if reid is None else round(reid, 4)
    res["models"] = {"slots": s_info, "state": g_info}
    res["timing_per_frame_1_thread"] = time_per_frame(
        encoder,
        entities,
        s_scorer,
        test_pixels.reshape(-1, 64, 64, 3)[: args.timing_frames],
        None if anchor_key is None else test[anchor_key].reshape(-1, 2)[: args.timing_frames],
    )
    res["data"] = {
        "episodes": args.episodes,
        "scripted_episodes": scripted,
        "steps": args.steps,
        "train_episodes": train.shape[0],
        "validation_episodes": val.shape[0],
        "held_out_episodes": test.shape[0],
        "collect_s": round(collect_s, 1),
        "encode_s": round(encode_s, 1),
    }
    tensors = {
        "test": test,
        "pixels": test_pixels,
        "slots": slot_puck,
        "state": state_puck,
        "seen": seen,
    }
    return res, tensors


def plot(n: int, tensors: dict, path: Path) -> None:
    test = tensors["test"]
    labels = test["next", "control"]
    score = labels.sum((-1, -2)) + 0.5 * test["scripted"][:, 0, 0].float()
    ep = int(score.argmax())
    pixels, slots, state = tensors["pixels"][ep], tensors["slots"][ep], tensors["state"][ep]
    control, seen = labels[ep], tensors["seen"][ep]
    t_len = pixels.shape[0]
    shown = np.linspace(0, t_len - 1, 8).round().astype(int)
    fig = plt.figure(figsize=(14, 2.2 + 2.2 * n))
    grid = fig.add_gridspec(1 + n, 8, height_ratios=[1.0] + [1.1] * n)
    for i, t in enumerate(shown):
        ax = fig.add_subplot(grid[0, i])
        ax.imshow(pixels[t].numpy())
        ax.set_title(f"t={t}", fontsize=8)
        ax.axis("off")
    steps = np.arange(t_len)
    for k in range(n):
        ax = fig.add_subplot(grid[1 + k, :])
        top = max(float(slots[:, k].max()), float(state[:, k].max()), 0.5) * 1.1
        ax.fill_between(steps, 0, top, where=control[:, k].numpy(), step="mid",
                        color="tab:green", alpha=0.2, label="true control")  # fmt: skip
        ax.plot(
            steps,
            slots[:, k].numpy(),
            ".-",
            color=RENDERED_PUCK[k] * 0.8,
            label="C(s_t) from pixels",
        )
        ax.plot(steps, state[:, k].numpy(), "k:", lw=1, label="C(s_t) from the true state")
        hidden = ~seen[:, k].numpy()
        ax.plot(steps[hidden], np.full(hidden.sum(), top * 0.95), "x", color="grey", ms=4,
                label="puck not seen (held or lost)")  # fmt: skip
        ax.set(xlim=(-0.5, t_len - 0.5), ylim=(0, top), ylabel=f"puck {k}: C(s_t)")
        ax.legend(loc="upper left", fontsize=7, ncol=4)
    ax.set_xlabel("step t")
    fig.suptitle(f"CAI from pixels, {n} puck(s), held-out episode {ep}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> dict:
    args = parse_args(argv)
    argv = sys.argv[1:] if argv is None else list(argv)
    command = shlex.join(["python", "benchmarks/influence_detection_slots.py", *argv])
    command = command.replace(str(Path.home()), "~")  # no machine paths in the results
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _main(args, command)
    finally:
        torch.set_num_threads(threads)


def _main(args, command: str) -> dict:
    args.out.parent.mkdir(parents=True, exist_ok=True)
    encoder = SlotEncoderTransform.from_checkpoint(args.encoder, **SLOT_PRESENCE["objects"])
    meta = encoder.checkpoint_metadata
    env_kwargs = {"image_size": tuple(encoder.image_size)}
    for option in ("camera_zoom", "robot_rgba"):
        if meta.get(option) is not None:
            env_kwargs[option] = meta[option]
    t0 = time.perf_counter()
    results, reid_broken = {}, {}
    for n in args.n_objects:
        results[str(n)], tensors = run(n, args, encoder, env_kwargs)
        if args.collect_only:
            continue
        tqdm.write(
            f"{n} puck(s): " + json.dumps({k: results[str(n)][k] for k in ("state", "slots")})
        )
        if n == max(args.n_objects):
            plot(n, tensors, args.out.with_suffix(".png"))
            # a slot model whose slots do not match across time: untrained, random initial slots
            _, build = load_slot_model(args.encoder)
            torch.manual_seed(args.seed)
            broken = SLOT_MODELS[build["model"]].build(**build["build_kwargs"])
            # every slot covering 0.2 % of the image counts (untrained masks are all spread
            # like the background, so "objects" presence would count none)
            broken_enc = SlotEncoderTransform(broken, init="random", **SLOT_PRESENCE["area"])
            test = tensors["test"]
            sub = test[: min(8, test.shape[0])]
            td = TensorDict({"pixels": tensors["pixels"][: sub.shape[0]]}, sub.shape)
            td["next", "pixels"] = torch.cat((td["pixels"][:, 1:], td["pixels"][:, -1:]), 1)
            td["next", "done"] = sub["next", "done"]
            encode(broken_enc, td)
            ent = SlotEntities(num_entities=n + 1 + args.extra_entities, alpha=args.alpha,
                               max_age=args.max_age, min_reid_rate=0.0)  # fmt: skip
            ent(td)
            reid_broken[str(n)] = {
                "model": f"untrained {build['model']} (seed {args.seed}), init='random', "
                "SLOT_PRESENCE['area']",
                "episodes": sub.shape[0],
                "reid_rate": None if ent.reid_rate is None else round(ent.reid_rate, 4),
            }
    out = {
        "command": command,
        "host": host_info(),
        "encoder": str(args.encoder.resolve().relative_to(ROOT))
        if args.encoder.resolve().is_relative_to(ROOT)
        else args.encoder.name,
        "env": {
            "name": "MultiObjectRearrange",
            "mode": "push",
            "action_mode": "xy",
            "control_labels": True,
            **{k: list(v) if isinstance(v, tuple) else v for k, v in env_kwargs.items()},
        },
        "config": {
            k: (str(v) if isinstance(v, Path) else v)
            for k, v in vars(args).items()
            if k not in ("out", "data_cache", "encoder")
        },
        "results": results,
        "reid_rate_broken_encoder": reid_broken,
        "targets": {
            "slots_auc_2_pucks": ">= 0.9",
            "slots_auc_vs_state_auc": "within 0.05",
            "encode_plus_score_ms_per_frame_1_core": "<= 20",
        },
        "total_s": round(time.perf_counter() - t0, 1),
    }
    if args.collect_only:
        return out
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1, allow_nan=False) + "\n")
    return out


if __name__ == "__main__":
    main()
