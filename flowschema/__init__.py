"""minwarp's data model and its files: SampleDomain, Ldi, FlowModel (and later Plan, OutputSpec).

Importing this package registers the minwarp USD schema (through :mod:`usd_plugin`), so
``import flowschema`` must come before the first USD stage is opened in the process; if it
does not, the import raises :class:`usd_plugin.errors.MinwarpError` saying so.
"""

import usd_plugin  # noqa: F401  (registers the schema)
