"""Farm work (frame ranges and numbered paths are :mod:`flowschema.frames`): progress and exit codes
for render-farm logs (:mod:`tools.farm.report`), the per-frame loop of the commands
(:mod:`tools.farm.run`)."""
