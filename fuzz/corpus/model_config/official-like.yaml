model:
  class_name: tttLRM
  transformer:
    d: 64
    n_layer: 2
    attn_head_dim: 32
    lact_head_dim: 64
  image_tokenizer:
    patch_size: 8
  gaussians:
    sh_degree: 0
  ref: ${model.transformer.d}
training:
  num_views: 4
  num_input_views: 2
