from dipcom_drake.policies.compact.configuration_compact import PRESETS, CompactConfig
from dipcom_drake.policies.compact.modeling_compact import CompactModel, CompactPolicy

__all__ = ["PRESETS", "CompactConfig", "CompactModel", "CompactPolicy"]
