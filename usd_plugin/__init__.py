"""What USD loads for minwarp: the codeless schema (registered on import), the scene adapter
(stage -> SceneSnapshot), and the validators.

Importing any minwarp package registers the schema with USD (:func:`usd_plugin.register.register`),
which must happen before the process opens its first USD stage; otherwise the import raises
:class:`usd_plugin.errors.MinwarpError` saying so (or set ``PXR_PLUGINPATH_NAME``, see
``python -m usd_plugin``).
"""

from usd_plugin.register import register as _register

_register()
