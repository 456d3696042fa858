"""The learned driver: ModelV2 (model), its inputs (features), checkpoints, training
(train), the in-process runner the node and the benchmark share (runner), the node
(policy_node), Grad-CAM saliency and the inference benchmark."""
