"""The area-level uncertainty network: ResNet-34 encoder, fold-ASPP context, gated decoder."""
