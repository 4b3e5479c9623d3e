"""mate_engine.models: the dual-branch denoiser (dual_unet), the latent codecs (codec), the depth network (depth_net).

Import from the submodules (`from mate_engine.models.dual_unet import DualUNet`); this package imports nothing so
that loading one model does not load the others.
"""
