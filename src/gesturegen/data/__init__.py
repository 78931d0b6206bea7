"""Training data: the SDT dataset format, a synthetic speaker, statistics, OpenPose import."""
