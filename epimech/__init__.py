"""epimech: continuum model of epithelial mechanics (Ishihara, Marcq & Sugimura 2017) on DOLFINx."""

import logging

__version__ = "0.1.0"

# A library leaves its log's destination to the application (the CLI: rank 0's stderr); without
# one, records are dropped rather than printed by logging's last-resort handler on every rank.
logging.getLogger(__name__).addHandler(logging.NullHandler())
