"""The toolkit's ground floor: plumbing every package shares (atomic files, hashing).

It imports nothing of the toolkit, so datagen, maskrg, pushdqn and pipelines can all use it
without an arrow pointing back up.
"""
