"""Buses, captures, truth files, recorded-sample tables and other files the runs read and write."""
