"""An example SweepLoc plugin package: `locate=least-squares`."""
