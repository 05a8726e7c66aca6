"""The ground floor: what every other package shares and nothing of theirs.

The data that flows between the stages (``core.types``), pose conversions (``core.geometry``), the
config section base (``core.configbase``), the latest-value hand-off between threads
(``core.latest``), the scene protocol of simulated cells (``core.scene``) and the errors that reach
the operator (``core.errors``). Nothing here imports another package of the project (checked by
import-linter, see ``docs/architecture.md``).
"""
