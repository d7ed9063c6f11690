# Sizes for a user's Drive360 copy: the paper's (a GPU), under the world's name.
defaults:
  - paper
  - _self_

name: drive360
