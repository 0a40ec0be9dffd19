"""corruptkit/shards"""
