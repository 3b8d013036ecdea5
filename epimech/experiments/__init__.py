"""From experiments to the model: segmented label images to cell shapes, stresses and initial shape
fields (``epimech shapes``), and scene parameters fitted to measured curves (``epimech fit``).

A top layer (docs/architecture.md): it uses physics, scene, discretisation and run; see
docs/experiments.md.
"""
