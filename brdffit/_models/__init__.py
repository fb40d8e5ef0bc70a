"""The models package: the BRDF classes, their registry and per-channel stacks."""

from .base import AbstractBRDF, AbstractLobeBRDF
from .lambert import Lambert
from .microfacet import AbstractMicrofacetBRDF, CookTorrance, TorranceSparrow
from .phong import BlinnPhong, Phong, PhongClassic
from .registry import (
    MODELS,
    channel_value,
    check_names,
    check_params,
    make_model,
    model_class,
    suggest,
)
from .stack import ChannelStack, ScaledBRDF, rebuild_model

__all__ = [
    "MODELS",
    "AbstractBRDF",
    "AbstractLobeBRDF",
    "AbstractMicrofacetBRDF",
    "BlinnPhong",
    "ChannelStack",
    "CookTorrance",
    "Lambert",
    "Phong",
    "PhongClassic",
    "ScaledBRDF",
    "TorranceSparrow",
    "channel_value",
    "check_names",
    "check_params",
    "make_model",
    "model_class",
    "rebuild_model",
    "suggest",
]
