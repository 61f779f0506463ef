"""The bench's YOLOv5 detector: datasets from the bench camera, the model, training, evaluation, export."""
