"""Vision: landmark detectors (trained or indexed by build-site), start-frame schedule, tracking."""
