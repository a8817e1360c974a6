"""Motion feature codecs: Babel's 135-D rotations and HumanML3D's 263-D joint features."""
from .babel import BabelCodec
from .humanml import HumanMLCodec, features_from_joints, recover_from_ric, to_z_up

__all__ = ["BabelCodec", "HumanMLCodec", "features_from_joints", "recover_from_ric", "to_z_up"]
