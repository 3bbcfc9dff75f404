"""NaVIDA's release prompts: the system prompt, VLN and IDS (DESIGN.md section 4).

The release text has no ``<image>`` placeholders (the paper's appendix shows them inline); the
images of a sample are given, in prompt order, by its ``frames`` column."""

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

def vln_prompt(instruction: str) -> str:
    return VLN_PROMPT.format(instruction=instruction)
