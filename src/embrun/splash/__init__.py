"""Splash upsampling: detect the splash of a particle Sequence, replace it by finer particles
in ballistic flight, and record where they fall back (:mod:`embrun.splash.process`)."""

from embrun.splash.process import SplashParams, SplashUpsampling, upsample

__all__ = ["SplashParams", "SplashUpsampling", "upsample"]
