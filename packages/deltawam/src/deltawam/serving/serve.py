"""`deltawam serve`: LeRobot's async-inference policy server with the DeltaWAM plugin in (`policy_server.start`)."""

from deltawam.configs import ServeConfig


def serve(config: ServeConfig) -> None:
    """Serve until interrupted."""
    # imported here: LeRobot's server module opens ./logs/policy_server_<time>.log as it is imported, so importing
    # this command's module (its tests do) must not
    from deltawam.serving.policy_server import SUPPORTED_POLICIES, start

    server, _ = start(config)
    print(f"policy server on {config.host}:{config.port} (policy types {', '.join(SUPPORTED_POLICIES)}); Ctrl-C stops")
    try:
        server.wait_for_termination()
    except KeyboardInterrupt:
        server.stop(grace=1.0)
