"""Deprecated since 0.2.0: the plugin manager moved to ``followme_core.plugin_system.manager`` (removed in 0.3.0).

``from followme_core.plugins import FollowMePlugins`` (the 0.1 plugin docs) keeps working with a
DeprecationWarning naming the new home.
"""

from followme_core._moved import forwarding

__getattr__ = forwarding("followme_core.plugins", "followme_core.plugin_system.manager", removed_in="0.3.0")
