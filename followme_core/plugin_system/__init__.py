"""The plugin system: the hooks a plugin implements (``hookspecs``) and the manager that loads
built-in and third-party plugins and registers what they provide (``manager``)."""
