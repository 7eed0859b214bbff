"""LeRobot's async policy server serves EvoScene in-process on 127.0.0.1, driven by its own gRPC messages."""

import pickle
import socket
import time

import pytest
import torch
from helpers import STATE_DIM, VIEWS, tiny_config, unit_stats
from helpers import robot_observation as raw_observation

grpc = pytest.importorskip("grpc", reason="LeRobot's async extra: pip install -e '.[async]'")

from lerobot.async_inference.configs import PolicyServerConfig  # noqa: E402
from lerobot.async_inference.helpers import RemotePolicyConfig, TimedAction, TimedObservation  # noqa: E402
from lerobot.transport import services_pb2, services_pb2_grpc  # noqa: E402
from lerobot.transport.utils import send_bytes_in_chunks  # noqa: E402
from lerobot.utils.feature_utils import hw_to_dataset_features  # noqa: E402

from lerobot_evoscene.modeling_evoscene import EvoScenePolicy  # noqa: E402
from lerobot_evoscene.processor_evoscene import make_evoscene_pre_post_processors  # noqa: E402
from lerobot_evoscene.tools import policy_server  # noqa: E402

CHUNK = 8


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def robot_features():
    return {**{f"s{i}": float for i in range(STATE_DIM)}, **{v: (32, 32, 3) for v in VIEWS}}


@pytest.fixture
def served(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # LeRobot's server logs under ./logs
    torch.manual_seed(0)
    cfg = tiny_config(chunk_size=CHUNK, n_action_steps=4, key_frame_offsets=[2, 4, 8])
    ckpt = tmp_path / "ckpt"
    policy = EvoScenePolicy(cfg)
    policy.save_pretrained(ckpt)
    stats = unit_stats()
    for proc in make_evoscene_pre_post_processors(cfg, dataset_stats=stats):
        proc.save_pretrained(ckpt)
    server_cfg = PolicyServerConfig(host="127.0.0.1", port=free_port(), inference_latency=0.0, obs_queue_timeout=10)
    server, servicer, port = policy_server.start_server(server_cfg)
    channel = grpc.insecure_channel(f"127.0.0.1:{port}")
    stub = services_pb2_grpc.AsyncInferenceStub(channel)
    grpc.channel_ready_future(channel).result(timeout=30)
    try:
        yield stub, servicer, ckpt
    finally:
        channel.close()
        server.stop(grace=None).wait(timeout=10)


def connect(stub, ckpt):
    stub.Ready(services_pb2.Empty(), timeout=30)
    spec = RemotePolicyConfig(policy_type="evoscene", pretrained_name_or_path=str(ckpt),
                              lerobot_features=hw_to_dataset_features(robot_features(), "observation",
                                                                      use_video=False),
                              actions_per_chunk=CHUNK, device="cpu")
    stub.SendPolicyInstructions(services_pb2.PolicySetup(data=pickle.dumps(spec)), timeout=60)


def robot_observation(seed: int) -> dict:
    return {**raw_observation(seed), "task": "reach the marker"}  # the robot client adds the task


def act(stub, timestep: int, seed: int) -> list:
    obs = TimedObservation(timestamp=time.time(), timestep=timestep, observation=robot_observation(seed),
                           must_go=True)
    stub.SendObservations(send_bytes_in_chunks(pickle.dumps(obs), services_pb2.Observation), timeout=30)
    reply = stub.GetActions(services_pb2.Empty(), timeout=60)
    chunk = pickle.loads(reply.data)  # nosec: our own server's reply, in this test
    assert chunk and all(isinstance(a, TimedAction) for a in chunk)
    return chunk


def spy(servicer):
    tickets = []
    state = servicer.policy._scene_state
    begin = state.begin

    def recording(*a, **k):
        tickets.append(begin(*a, **k))
        return tickets[-1]

    state.begin = recording
    return tickets


def test_three_chunks_advance_the_prior_by_the_timestep_difference(served):
    stub, servicer, ckpt = served
    connect(stub, ckpt)
    tickets = spy(servicer)
    chunks = [act(stub, 0, 1), act(stub, 4, 2), act(stub, 6, 3)]
    assert [c[0].get_timestep() for c in chunks] == [0, 4, 6]
    assert len(chunks[0]) == CHUNK
    assert tickets[0].prior is None  # first observation of the episode: cold prior
    assert [t.executed_steps for t in tickets[1:]] == [4, 2]
    assert all(t.prior is not None for t in tickets[1:])


def test_a_new_episode_or_client_starts_from_the_cold_prior(served):
    stub, servicer, ckpt = served
    connect(stub, ckpt)
    tickets = spy(servicer)
    act(stub, 0, 1)
    act(stub, 4, 2)
    act(stub, 0, 3)  # the client's timestep went back: a new episode
    assert tickets[1].prior is not None and tickets[2].prior is None
    connect(stub, ckpt)  # a client (re)connecting sends new instructions: a fresh policy, reset
    tickets = spy(servicer)
    act(stub, 10, 1)
    assert tickets[0].prior is None


def test_server_binds_to_loopback_by_default(monkeypatch):
    seen = {}

    def fake_start(cfg, max_workers=4):
        seen["host"] = cfg.host
        raise SystemExit(0)

    monkeypatch.setattr(policy_server, "start_server", fake_start)
    with pytest.raises(SystemExit):
        policy_server.main(["--port=50999"])
    assert seen["host"] == "127.0.0.1"


def test_a_second_server_on_a_taken_port_refuses_to_start(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    port = free_port()
    first, _, bound = policy_server.start_server(PolicyServerConfig(host="127.0.0.1", port=port))
    try:
        assert bound == port
        with pytest.raises(SystemExit, match=rf"Could not bind the policy server to 127.0.0.1:{port} \(port in use\?\)"):
            policy_server.main([f"--port={port}"])
    finally:
        first.stop(grace=None).wait(timeout=10)
