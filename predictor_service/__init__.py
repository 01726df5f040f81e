"""The PSO-LSTM tracking-error predictor: training and the online forecast/alert service."""
