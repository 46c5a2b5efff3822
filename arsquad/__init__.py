"""arsquad: train linear quadcopter controllers with Augmented Random Search, fly them via MAVLink.

Importing the package registers the gymnasium environments `arsquad/Hover-v0` and
`arsquad/Takeoff-v0` by string entry points; nothing else of the package is imported here, and
not gymnasium either (0.1-0.2 s that `arsquad train` and the MAVLink pilot do not need): if
gymnasium is already imported the envs are registered at once, else when gymnasium's import
completes (a hook on sys.meta_path that removes itself then), so `gym.make("arsquad/Hover-v0")`
works whichever of the two a user imports first.
"""

import sys

__version__ = "0.1.0"

ENV_IDS = (("arsquad/Hover-v0", "hover"), ("arsquad/Takeoff-v0", "takeoff"))


def _register() -> None:
    from gymnasium.envs.registration import register, registry

    for env_id, task in ENV_IDS:
        if env_id in registry:
            continue
        register(
            id=env_id,
            entry_point="arsquad.envs.single:QuadEnv",
            vector_entry_point="arsquad.envs.vector:QuadVectorEnv",
            kwargs={"task": task},
        )


class _RegisterWhenGymnasiumLoads:
    """A meta path finder for the module `gymnasium` only: it lets the other finders find it and
    wraps the loader so that, once gymnasium's own import has run, the envs are registered."""

    def find_spec(self, name, path=None, target=None):
        if name != "gymnasium":
            return None
        sys.meta_path.remove(self)  # once: whatever happens, the hook is gone
        spec = None
        for finder in list(sys.meta_path):  # the other finders, in their order, as import would
            find_spec = getattr(finder, "find_spec", None)
            spec = find_spec(name, path, target) if find_spec is not None else None
            if spec is not None:
                break
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec  # (no gymnasium: a companion computer running only policies needs none)
        spec.loader = _RegisteringLoader(spec.loader)
        return spec


class _RegisteringLoader:
    """gymnasium's own loader, registering the envs after it has executed the module."""

    def __init__(self, inner):
        self._inner = inner

    def __getattr__(self, name):  # everything else (resource readers, is_package, ...) is gymnasium's
        return getattr(self._inner, name)

    def create_module(self, spec):
        return self._inner.create_module(spec)

    def exec_module(self, module):
        self._inner.exec_module(module)
        _register()


if sys.modules.get("gymnasium") is not None:
    _register()
elif not any(isinstance(f, _RegisterWhenGymnasiumLoads) for f in sys.meta_path):
    sys.meta_path.insert(0, _RegisterWhenGymnasiumLoads())
