"""detect=sift: training-free feature matching against the landmark images (paper 4.1 stand-in).

Each landmark's board rendering and survey crops are indexed by build-site; a frame's
features are matched with a ratio test and verified by a RANSAC homography
(docs/detector-sift.md).
"""

from __future__ import annotations

from sweeploc_cli.core.hookspecs import hookimpl
from sweeploc_cli.stagekit.detect_stage import DetectorStage


class SiftDetectorStage(DetectorStage):
    name = "sift"
    preference = 10  # the default where the site has no cnn detector built
    family = "sift"
    version = 1
    description = "SIFT matching against the indexed landmark images, RANSAC-verified"


@hookimpl
def sweeploc_register_stages(register):
    register(SiftDetectorStage)
