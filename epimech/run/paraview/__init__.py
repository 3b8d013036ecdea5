"""ParaView: ``view_script`` writes DIR/view.py from ``paraview_view`` (run by ParaView's Python, never
imported); ``offscreen`` runs pvbatch under xvfb-run.
"""
