"""Patient records and the rules of who may see and change them."""
