"""LeRobot's async policy server, with EvoScene accepted and its recurrent prior kept per episode.

    evoscene-policy-server [--host=127.0.0.1] [--port=8080] [--fps=30] [--inference_latency=0.033]

Any LeRobot robot client then connects with `--policy_type=evoscene --pretrained_name_or_path=CKPT`. Needs
LeRobot's async extra: `pip install -e ".[async]"`.

This is LeRobot's own `PolicyServer` (lerobot.async_inference.policy_server) with three additions:
- `evoscene` joins the policy types it accepts;
- the policy is reset when a client connects or sends new instructions, and when an observation's timestep
  goes backwards (the client restarted its count: a new episode), so no prior leaks across episodes or clients;
- each chunk is told how many actions ran since the previous observation it answered: the difference of the
  two observations' timesteps (the client executes chunk k's actions at timesteps i_0, i_0+1, ... from the
  observation's own), capped at the actions it was sent.

LeRobot's server unpickles whatever a client sends (its SendPolicyInstructions and SendObservations), so
anyone who can reach the port can run code on this machine. It binds to 127.0.0.1 unless `--host` says otherwise; never expose it
beyond a network you trust.
"""

from __future__ import annotations

import logging
from concurrent import futures

DEFAULT_HOST = "127.0.0.1"


def _server_module():
    try:
        from lerobot.async_inference import constants, policy_server
    except ImportError as e:  # grpcio is LeRobot's `async` extra
        raise SystemExit(f"The async policy server needs LeRobot's async extra ({e}). Install it with "
                         "`pip install -e \".[async]\"` in this project (or `pip install 'lerobot[async]==0.6.1'`).")
    if "evoscene" not in constants.SUPPORTED_POLICIES:
        # The server checks this very list object (imported by name), so extending it admits evoscene.
        constants.SUPPORTED_POLICIES.append("evoscene")
    return policy_server


def make_server_class():
    policy_server = _server_module()

    class EvoScenePolicyServer(policy_server.PolicyServer):
        """PolicyServer that resets EvoScene per episode and reports executed counts to it."""

        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self._last_timestep = None  # the timestep of the observation the last chunk was planned from

        def _new_episode(self) -> None:
            self._last_timestep = None
            if self.policy is not None:
                self.policy.reset()

        def Ready(self, request, context):  # noqa: N802  (gRPC method name)
            out = super().Ready(request, context)
            self._new_episode()
            return out

        def SendPolicyInstructions(self, request, context):  # noqa: N802
            out = super().SendPolicyInstructions(request, context)
            self._new_episode()
            return out

        def _get_action_chunk(self, observation):
            timestep = self.last_processed_obs.get_timestep()  # set by the caller just before this call
            last = self._last_timestep
            kwargs = {}
            if self.policy.config.type == "evoscene":
                if last is not None and timestep <= last:
                    self.logger.info(f"Observation timestep went back from {last} to {timestep}: new episode")
                    self._new_episode()
                    last = None
                if last is not None:
                    kwargs["executed_steps"] = min(timestep - last, self.actions_per_chunk,
                                                   self.policy.config.chunk_size)
            self._last_timestep = timestep
            chunk = self.policy.predict_action_chunk(observation, **kwargs)
            if chunk.ndim != 3:
                chunk = chunk.unsqueeze(0)
            return chunk[:, : self.actions_per_chunk, :]

    return EvoScenePolicyServer


def start_server(cfg, max_workers: int = 4):
    """Build and start the gRPC server; returns (grpc server, servicer). `cfg` is a PolicyServerConfig."""
    import grpc
    from lerobot.transport import services_pb2_grpc

    servicer = make_server_class()(cfg)
    # gRPC sets SO_REUSEPORT by default: a second server would then share the port and the kernel would split
    # clients between the two, so a robot could talk to a stale policy. One server per port.
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=max_workers), options=[("grpc.so_reuseport", 0)])
    services_pb2_grpc.add_AsyncInferenceServicer_to_server(servicer, server)
    try:
        port = server.add_insecure_port(f"{cfg.host}:{cfg.port}")
    except RuntimeError:  # newer grpcio raises where older ones return 0
        port = 0
    if port == 0:
        raise SystemExit(f"Could not bind the policy server to {cfg.host}:{cfg.port} (port in use?); pass --port.")
    server.start()
    servicer.logger.info(f"EvoScene policy server on {cfg.host}:{port}")
    return server, servicer, port


def main(argv=None) -> None:
    import sys

    import draccus

    _server_module()
    from lerobot.async_inference.configs import PolicyServerConfig

    args = list(sys.argv[1:] if argv is None else argv)
    if not any(a.startswith("--host") for a in args):
        args.append(f"--host={DEFAULT_HOST}")  # LeRobot's default, "localhost", may resolve beyond loopback
    cfg = draccus.parse(PolicyServerConfig, args=args)
    if cfg.host not in (DEFAULT_HOST, "localhost", "::1"):
        logging.warning("The policy server unpickles what clients send: binding to %s lets anyone who reaches "
                        "that address run code here. Use it only on a network you trust.", cfg.host)
    server, _, _ = start_server(cfg)
    server.wait_for_termination()


if __name__ == "__main__":
    main()
