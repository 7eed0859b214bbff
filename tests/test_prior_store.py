"""train_prior_mode="stored": what a frame hands on is kept, read back by frame t+P of the same episode only,
saved with training checkpoints, absent from exports, and the same in every process."""

import pytest
import torch
import torch.multiprocessing as mp
from helpers import make_batch, tiny_config
from safetensors.torch import load_file, save_file

from lerobot_evoscene.configuration_evoscene import EvoSceneConfigError
from lerobot_evoscene.model.inputs import EvoSceneInputError
from lerobot_evoscene.model.scene_prefix import standardize
from lerobot_evoscene.modeling_evoscene import EvoScenePolicy
from lerobot_evoscene.memory.scene_prior_store import STORE_DTYPE, STORE_FILE, ScenePriorStore

P = 4  # n_action_steps: the stored prior of frame t serves frame t + P


def build(**kw):
    torch.manual_seed(0)
    p = EvoScenePolicy(tiny_config(train_prior_mode="stored", n_action_steps=P, **kw))
    p.train()
    return p


def framed(cfg, index, episode, seed=0):
    batch = make_batch(cfg, b=len(index), seed=seed)
    batch["index"] = torch.tensor(index)
    batch["episode_index"] = torch.tensor(episode)
    return batch


def test_first_pass_is_cold_and_stores_what_each_frame_hands_on():
    p = build()
    batch = framed(p.config, [10, 11], [0, 0])
    _, logs = p.forward(batch)
    assert logs["stored_prior"] == 0.0 and len(p._prior_store) == 2
    # Without a Scene Predictor the chunk's scene target is its own standardized s_p at every key frame.
    inp = p._inputs(batch, training=True)
    with torch.no_grad():
        s_p = p.model.encode_prefix(inp.images, inp.lang_tokens, inp.lang_mask, p.model.first_chunk_prior(2)).s_p
    stored = p._prior_store.state_dict()
    assert stored["index"].tolist() == [10, 11] and stored["prior"].dtype == STORE_DTYPE
    torch.testing.assert_close(stored["prior"].float(), standardize(s_p.float()).to(STORE_DTYPE).float())


def test_frame_t_plus_p_of_the_same_episode_reads_it_and_nothing_else_does():
    p = build()
    p.forward(framed(p.config, [10, 11], [0, 0]))
    # 14 <- 10 (same episode); 15 <- 11 but episode 1 (another episode's frame); 13 <- 9 (never stored).
    batch = framed(p.config, [14, 15, 13], [0, 1, 0], seed=1)
    inp = p._inputs(batch, training=True)
    prior, logs, _ = p._training_prior(inp, batch)
    cold = p.model.first_chunk_prior(3)
    assert logs["stored_prior"] == pytest.approx(1 / 3)
    torch.testing.assert_close(prior[0], p._prior_store._prior[10].float())
    torch.testing.assert_close(prior[1], cold[1])
    torch.testing.assert_close(prior[2], cold[2])
    assert not torch.allclose(prior[0], cold[0])
    # The stored prior changes what the chunk sees: s_p differs from the cold start's.
    with torch.no_grad():
        warm = p.model.encode_prefix(inp.images, inp.lang_tokens, inp.lang_mask, prior).s_p
        base = p.model.encode_prefix(inp.images, inp.lang_tokens, inp.lang_mask, cold).s_p
    assert not torch.allclose(warm[0], base[0], atol=1e-4) and torch.allclose(warm[1], base[1], atol=1e-6)
    loss, _ = p.forward(batch)
    loss.backward()  # no gradient reaches the store: it holds detached tensors
    assert all(not t.requires_grad for t in p._prior_store._prior.values())


def test_store_is_saved_with_training_checkpoints_and_left_out_of_exports(tmp_path):
    p = build()
    p.forward(framed(p.config, [3, 7, 8], [0, 0, 1]))
    p.save_pretrained(tmp_path / "train")
    assert (tmp_path / "train" / STORE_FILE).is_file()
    again = EvoScenePolicy.from_pretrained(tmp_path / "train")
    a, b = p._prior_store.state_dict(), again._prior_store.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    p.eval()
    p.save_pretrained(tmp_path / "deploy")
    assert not (tmp_path / "deploy" / STORE_FILE).exists()


def test_store_needs_frame_keys_and_scene_tokens():
    p = build()
    with pytest.raises(EvoSceneInputError, match="index.*episode_index.*LeRobotDataset"):
        p.forward(make_batch(p.config))
    with pytest.raises(EvoSceneConfigError, match="train_prior_mode.*scene_tokens"):
        tiny_config(train_prior_mode="stored", scene_tokens=False, prior_mode="cold")


def _write_in_process(rank: int, world: int, init: str, out: str) -> None:
    import torch.distributed as dist

    dist.init_process_group("gloo", init_method=init, rank=rank, world_size=world)
    store = ScenePriorStore()
    rows = 2 + rank  # per-process batches of different sizes (a last, partial batch)
    index = torch.arange(rows) + 100 * rank
    store.write(index, torch.full((rows,), rank), torch.full((rows, 3, 5), float(rank + 1)))
    save_file(store.state_dict(), f"{out}/rank{rank}.safetensors")
    dist.destroy_process_group()


@pytest.mark.slow  # two processes over gloo
def test_every_process_keeps_every_write(tmp_path):
    mp.spawn(_write_in_process, args=(2, f"file://{tmp_path}/pg", str(tmp_path)), nprocs=2, join=True)
    s0, s1 = (load_file(str(tmp_path / f"rank{r}.safetensors")) for r in (0, 1))
    assert s0["index"].tolist() == [0, 1, 100, 101, 102]
    assert all(torch.equal(s0[k], s1[k]) for k in s0)
    assert s0["prior"][:2].eq(1).all() and s0["prior"][2:].eq(2).all() and s0["episode"].tolist() == [0, 0, 1, 1, 1]
