"""Perception at the edge: camera sources, the YOLOv5 runtime (onnxruntime), detections to bearings."""
