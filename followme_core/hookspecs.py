"""Deprecated since 0.2.0: the hook specifications moved to ``followme_core.plugin_system.hookspecs`` (removed in 0.3.0).

Plugins mark their hooks with ``followme_core.hookimpl``.
"""

from followme_core._moved import forwarding

__getattr__ = forwarding("followme_core.hookspecs", "followme_core.plugin_system.hookspecs", removed_in="0.3.0")
