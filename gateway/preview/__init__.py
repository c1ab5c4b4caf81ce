"""Road preview for the cloud (thesis chapter 5): crowdsourced roughness segments and the potholes ahead."""
