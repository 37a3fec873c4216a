"""curriculum-parkour: Go2 box climbing with PPO on MuJoCo MJX and a performance curriculum."""

__version__ = "0.1.0"
