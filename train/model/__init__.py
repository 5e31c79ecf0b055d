"""Detectors of the paper (Mask R-CNN with KL or CE mask loss, Faster R-CNN) on torchvision."""
