"""LeRobot's async-inference policy server (`lerobot.async_inference.policy_server`) with DeltaWAM in: `deltawam serve`.

LeRobot's own entry point cannot serve the plugin: it never imports third-party plugins, and it accepts only the
policy types of its fixed `SUPPORTED_POLICIES` list (no hook extends it). This starts the same gRPC service with the
plugin imported and `deltawam` on that list, and, for a DeltaWAM policy only, puts a `StepTimeline` between the
service and the policy: every observation that arrives is filed at its control step (LeRobot's server would hand the
policy only those it predicts from, in arrival order), and the executed actions are inferred from the chunks sent.
Other policy types are served exactly as LeRobot serves them. Clients are LeRobot's `robot_client`, unchanged.
"""

import logging
from concurrent import futures

import grpc
import torch
from lerobot.async_inference.configs import PolicyServerConfig, get_aggregate_function
from lerobot.async_inference.constants import SUPPORTED_POLICIES
from lerobot.async_inference.helpers import TimedAction, TimedObservation, raw_observation_to_observation
from lerobot.async_inference.policy_server import PolicyServer
from lerobot.transport import services_pb2_grpc

from deltawam.configs import ServeConfig
from deltawam.lerobot.modeling_deltawam import DeltaWAMPolicy
from deltawam.online import OnlinePolicy
from deltawam.serving.timeline import Aggregate, StepTimeline

log = logging.getLogger(__name__)


class DeltaWAMPolicyServer(PolicyServer):
    """LeRobot's `PolicyServer`; with a DeltaWAM policy loaded, one `StepTimeline` for the connected client (LeRobot's
    server serves one client at a time: `Ready` starts over)."""

    def __init__(self, config: PolicyServerConfig, aggregate: Aggregate):
        super().__init__(config)
        self.aggregate = aggregate  # the client's --aggregate_fn_name: the timeline merges chunks as the client does
        self.timeline: StepTimeline | None = None

    def Ready(self, request, context):  # noqa: N802 (gRPC's name)
        self.timeline = None
        return super().Ready(request, context)

    def SendPolicyInstructions(self, request, context):  # noqa: N802
        reply = super().SendPolicyInstructions(request, context)
        if isinstance(self.policy, DeltaWAMPolicy):
            wam = self.policy.model.config
            if abs(wam.fps - self.config.fps) > 1e-6:
                log.warning("the policy runs at %g fps, the server at %d: its context spacing is counted in control "
                            "steps, so run the client at --fps=%g", wam.fps, self.config.fps, wam.fps)  # fmt: skip
            online = OnlinePolicy(self.policy.model, precision=self.policy.config.inference_precision)
            self.timeline = StepTimeline(online, self.aggregate)
        return reply

    def _enqueue_observation(self, obs: TimedObservation) -> bool:
        """Every observation LeRobot receives passes here, whether or not it is then predicted from."""
        if self.timeline is not None:
            self.timeline.arrive(obs.get_timestep(), self._frame(obs))
        return super()._enqueue_observation(obs)

    def _frame(self, obs: TimedObservation) -> dict:
        """The observation in the envs convention, through LeRobot's own steps (resize to the policy's image
        features, the saved preprocessor)."""
        batch = raw_observation_to_observation(obs.get_observation(), self.lerobot_features, self.policy_image_features)
        return self.policy.observations(self.preprocessor(batch))[0]

    def _predict_action_chunk(self, observation_t: TimedObservation) -> list[TimedAction]:
        if self.timeline is None:
            return super()._predict_action_chunk(observation_t)
        step = observation_t.get_timestep()
        chunk = torch.from_numpy(self.timeline.predict(step)[: self.actions_per_chunk])
        self.last_processed_obs = observation_t
        actions = self.postprocessor(chunk).detach().cpu()  # to dataset units and the cpu (the saved pipeline)
        self.timeline.sent(step, chunk)  # the history is kept in the policy's units, as the client blends them
        return self._time_action_chunk(observation_t.get_timestamp(), list(actions), step)


def start(config: ServeConfig) -> tuple[grpc.Server, DeltaWAMPolicyServer]:
    """The service started on `config.host:config.port` (returns at once; `deltawam serve` waits)."""
    # LeRobot checks a client's policy type against this module-level list and offers no way to add to it: DeltaWAM
    # is added here, in place, where the server starts (the server module holds the same list object).
    if "deltawam" not in SUPPORTED_POLICIES:
        SUPPORTED_POLICIES.append("deltawam")
    lerobot_config = PolicyServerConfig(host=config.host, port=config.port, fps=config.fps,
                                        inference_latency=config.inference_latency,
                                        obs_queue_timeout=config.obs_queue_timeout)  # fmt: skip
    servicer = DeltaWAMPolicyServer(lerobot_config, get_aggregate_function(config.aggregate_fn_name))
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
    services_pb2_grpc.add_AsyncInferenceServicer_to_server(servicer, server)
    server.add_insecure_port(f"{config.host}:{config.port}")  # raises where it cannot listen
    server.start()
    return server, servicer
