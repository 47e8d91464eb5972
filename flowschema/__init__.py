"""minwarp's data model and its files: SampleDomain, Ldi, FlowModel (and later Plan, OutputSpec).

Importing this package registers the minwarp USD schema (:func:`usd_plugin.register.register`),
so ``import flowschema`` must come before the first USD stage is opened in the process; if it
does not, the import raises :class:`usd_plugin.errors.MinwarpError` saying so.
"""

from usd_plugin.register import register as _register

_register()
