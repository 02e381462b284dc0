"""Networks: the UCFNet stereo network, the area-level uncertainty network, the monocular depth network."""

from ucfnet.models.resnet import ResNet34Encoder
from ucfnet.models.ucfnet import StereoNetworkError, UCFNet

__all__ = ["ResNet34Encoder", "StereoNetworkError", "UCFNet"]
