"""arsquad: train linear quadcopter controllers with Augmented Random Search, fly them via MAVLink.

Importing the package registers the gymnasium environments `arsquad/Hover-v0` and
`arsquad/Takeoff-v0` by string entry points; nothing else of the package is imported here.
"""

__version__ = "0.1.0"


def _register() -> None:
    try:
        from gymnasium.envs.registration import register, registry
    except ImportError:  # a companion computer running only policies needs no gymnasium
        return

    for env_id, task in (("arsquad/Hover-v0", "hover"), ("arsquad/Takeoff-v0", "takeoff")):
        if env_id in registry:
            continue
        register(
            id=env_id,
            entry_point="arsquad.envs.single:QuadEnv",
            vector_entry_point="arsquad.envs.vector:QuadVectorEnv",
            kwargs={"task": task},
        )


_register()
