import carpool

print(carpool.__version__)
