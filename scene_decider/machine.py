"""The machine a run used, for the budget next to every figure (pure standard library, no ROS)."""
from __future__ import annotations

import os
import platform
from collections.abc import Iterable
from pathlib import Path


def cpu_model(fallback: str = "") -> str:
    """The CPU's model name from /proc/cpuinfo; ``platform.processor()`` or ``fallback`` where absent."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or fallback


def machine_description() -> dict:
    """The machine a run used: CPU model, cores, OS, Python (for the budget of every number)."""
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(), "hostname": platform.node()}


def summary(description: dict | None = None) -> str:
    """"<CPU model>, <N> cores" of a :func:`machine_description` (this machine's when None; "?" for an entry a
    stored description lacks): the ``machine`` of a policy's metadata and of the results pages."""
    d = machine_description() if description is None else description
    return f"{d.get('cpu', '?')}, {d.get('cores', '?')} cores"


EVALUATION_PACKAGES = ("torch", "torch_geometric", "libsumo", "gymnasium", "ray", "numpy", "pandas", "scipy", "matplotlib")


def package_versions(names: Iterable[str] = EVALUATION_PACKAGES, missing: str = "") -> dict[str, str]:
    """Installed version of each distribution in ``names`` (``missing`` for one not installed)."""
    from importlib import metadata

    out = {}
    for name in names:
        try:
            out[name] = metadata.version(name.replace("_", "-"))
        except metadata.PackageNotFoundError:
            out[name] = missing
    return out
