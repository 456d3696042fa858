"""The networks and what they take: ModelV2 and its baselines (model), the image and goal
inputs (inputs), the checkpoint format (checkpoint), the thesis's ModelV1 and its text
encoder (modelv1, modelv1_text), Grad-CAM saliency."""
