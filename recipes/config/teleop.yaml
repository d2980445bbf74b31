# python recipes/teleop.py env=wheelchair_static out=outputs/demo
defaults:
  - env: car_pedal
  - _self_

out: outputs/demo        # where the demonstration TensorDict is written (memmap; outputs/ is git-ignored)
frames: null             # steps to drive; null: the env's demo_frames or frames_per_iteration
seed: 0
threads: 1
screenshot: null         # a PNG of the window at the end
human:
  input: keyboard        # keyboard | gamepad | scripted (the env's scripted oracle plays the person)
  keymap: null           # null: the env's
  realtime: true
  cue: false
hydra:
  run:
    dir: outputs/teleop/${now:%Y-%m-%d_%H-%M-%S}
