"""NaVIDA's release prompts (system prompt, VLN, IDS) and the paper's ablation prompts."""

SYSTEM_PROMPT = "You are a helpful assistant."

VLN_PROMPT = (
    "Imagine you are a robot programmed for navigation tasks. You have been given a video of historical "
    "observations and an image of the current observation. Your assigned task is: '{instruction}'. Analyze "
    "this series of images to decide your next move, which could involve turning left or right by a "
    "specific degree or moving forward a certain distance."
)

IDS_PROMPT = (
    "Imagine you are a robot programmed for navigation tasks. You have been given an image of current view "
    "and an image of the goal view. Analyze the two images to predict the navigation action that would move "
    "the robot from the current viewpoint to the goal view, which could involve turning left or right by a "
    "specific degree or moving forward a certain distance."
)

IDS_MCQ_PROMPT = (
    "Imagine you are a robot programmed for navigation tasks. You have been given an image of current view "
    "<image> and an image of the goal view <image>. Analyze the two images to predict the navigation action "
    "that would move the robot from the current viewpoint to the goal view. Select the correct answer from "
    "the four options (A, B, C, or D). Options: \n A. {a}\n B. {b}\n C. {c}\n D. {d}"
)

FORWARD_DYNAMICS_PROMPT = (
    "Imagine you are a robot programmed for navigation tasks. You have been given a video of historical "
    "observations: {history} and current observation: <image>. Your assigned task is: {instruction}. "
    "Analyze this series of images to predict the future observation."
)

IMAGE_SIZE = (308, 252)
"""(width, height) the model sees; resizing happens in the training module, not in the shards."""


def vln_prompt(instruction: str) -> str:
    return VLN_PROMPT.format(instruction=instruction)
