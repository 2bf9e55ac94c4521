"""Turn SAPIEN's low-level "no Vulkan device" errors into one clear message with the fix."""

from __future__ import annotations

import contextlib
import os

# Substrings SAPIEN 3.0 uses when it cannot create a Vulkan instance or device.
_VULKAN_ERROR_MARKERS = (
    "failed to find a rendering device",
    "ErrorIncompatibleDriver",
    "ErrorInitializationFailed",
    "vk::createInstance",
    "Vulkan",
)
MIN_MESA = "24.3"


class VulkanUnavailableError(RuntimeError):
    """SAPIEN found no usable Vulkan device."""


def install_command() -> str:
    """The command that installs a working software Vulkan driver on this OS."""
    codename = ""
    with contextlib.suppress(OSError):
        with open("/etc/os-release") as f:
            for line in f:
                if line.startswith("VERSION_CODENAME="):
                    codename = line.split("=", 1)[1].strip().strip('"')
    sudo = "" if os.geteuid() == 0 else "sudo "
    if codename == "bookworm":
        return (f"{sudo}bash scripts/ensure_vulkan.sh (from an o3f-maniskill clone), or add the "
                f"bookworm-backports suite to apt and run "
                f"'{sudo}apt-get install -t bookworm-backports mesa-vulkan-drivers libvulkan1'")
    return f"{sudo}apt-get install mesa-vulkan-drivers libvulkan1 (Mesa >= {MIN_MESA})"


def is_vulkan_error(err: BaseException) -> bool:
    return isinstance(err, RuntimeError) and any(m in str(err) for m in _VULKAN_ERROR_MARKERS)


@contextlib.contextmanager
def vulkan_errors_explained():
    """Re-raise SAPIEN's Vulkan failures as VulkanUnavailableError with the fix in the message."""
    try:
        yield
    except RuntimeError as err:
        if not is_vulkan_error(err):
            raise
        raise VulkanUnavailableError(
            f"SAPIEN found no Vulkan device ({err}). On a machine without an NVIDIA driver install "
            f"Mesa's software Vulkan (lavapipe) >= {MIN_MESA}: {install_command()}. "
            "For physics only, pass render_backend='none'."
        ) from None
