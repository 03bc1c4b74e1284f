"""Splash upsampling (issue 17): detection of the ballistic particles, finer particles seeded from
them and moved ballistically, and small waves on the calm parts of the surface where they land
(:mod:`embrun.splash.waves`)."""
