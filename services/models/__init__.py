"""Learned models shared by the services that fit them and the ones that predict locally."""
