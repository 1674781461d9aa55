from dipcom_drake.policies.dipcom.configuration_dipcom import PRESETS, DipcomConfig
from dipcom_drake.policies.dipcom.modeling_dipcom import DipcomModel, DipcomPolicy

__all__ = ["PRESETS", "DipcomConfig", "DipcomModel", "DipcomPolicy"]
