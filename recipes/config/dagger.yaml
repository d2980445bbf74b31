# python recipes/dagger.py env=car_pedal: recipes/mmdil.py with method=dagger
defaults:
  - mmdil
  - _self_

method: dagger
