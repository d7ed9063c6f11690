# @package model.net.visual_map
# Visual map (paper IV-A.3): AlexNet features on the render of step t, adaptive max-pool,
# linear to the latent z_M. Which render (here | tomtom) is model.net.render_key.
_target_: semdrive.models.visual_map.VisualMapEncoder
latent_dim: ${size.map_latent}
pool_size: ${size.map_pool}
weights_path: null          # local torchvision ImageNet alexnet state dict; null = random
