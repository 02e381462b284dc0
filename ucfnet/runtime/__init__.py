"""What every stage does first: validate params, pin threads, seed, pick the device; the paths it uses.

Light on purpose: ``import ucfnet.runtime.stage`` loads the params schema and the runtime helpers,
never a network, a loss or a dataset.
"""
