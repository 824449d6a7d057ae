"""A network configuration small enough for millisecond forward passes in tests."""

from model.config import ModelConfig


def tiny_config(**overrides) -> ModelConfig:
    base = dict(
        input_width=96,
        input_height=64,
        base_width=8,
        attention_heads=2,
        head_dim=8,
        context_dim=16,
        mlp_dim=16,
    )
    base.update(overrides)
    return ModelConfig(**base)
