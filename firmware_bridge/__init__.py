"""The flight "firmware": estimator, controllers, allocation and the links to plant and ground station."""
