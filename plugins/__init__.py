"""The built-in plugins, registered from followme_core.plugin_system.manager.BUILTIN_PLUGINS."""
