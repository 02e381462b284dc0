"""Networks: the UCFNet stereo network, the area-level uncertainty network, the monocular depth network."""

from ucfnet.models.area_net import AreaUncertaintyNet
from ucfnet.models.mono import MonoDepthNet
from ucfnet.models.resnet import ResNet34Encoder
from ucfnet.models.ucfnet import StereoNetworkError, UCFNet

__all__ = ["AreaUncertaintyNet", "MonoDepthNet", "ResNet34Encoder", "StereoNetworkError", "UCFNet"]
