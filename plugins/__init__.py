"""Built-in SweepLoc stage plugins (installed as the import package `sweeploc_plugins`).

Stage implementations arrive with the pipeline issue; each registers through the `sweeploc`
entry-point group exactly as a third-party plugin would.
"""
