"""epimech: continuum model of epithelial mechanics (Ishihara, Marcq & Sugimura 2017) on DOLFINx."""

__version__ = "0.1.0"
