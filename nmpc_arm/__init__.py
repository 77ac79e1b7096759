"""nmpc_arm: model-based control of pneumatically actuated, inflatable soft robot arms."""

__version__ = "0.1.0"
